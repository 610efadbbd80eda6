"""Pure learning cores (numpy only, no ROS): controller, fitness, PSO, Q-table, Q-network.

Every state array has arbitrary leading ("run") dimensions, so the same functions drive one
ROS agent (no leading dimensions) and a vectorised batch of thousands of runs. The learners
are modules with explicit params, state and generator: ``pso.init(rng, params)``,
``qtable.update(state, params, ...)``, ``qnet.act(rng, state, params, proximity)``.
"""

from robot_agent.core import pso, qnet, qtable
from robot_agent.core.controller import (
    CONTROLS,
    PROXIMITY_SENSORS,
    SENSOR_THRESHOLD,
    WEIGHTS,
    Control,
    binarise,
    braitenberg,
    quantise,
)
from robot_agent.core.fitness import FitnessAccumulator, step_fitness
from robot_agent.core.pso import PsoParams, PsoState
from robot_agent.core.qnet import QNetParams, QNetState
from robot_agent.core.qtable import QTableParams, QTableState
from robot_agent.core.softmax import sample_softmax, softmax

__all__ = [
    "CONTROLS",
    "PROXIMITY_SENSORS",
    "SENSOR_THRESHOLD",
    "WEIGHTS",
    "Control",
    "FitnessAccumulator",
    "PsoParams",
    "PsoState",
    "QNetParams",
    "QNetState",
    "QTableParams",
    "QTableState",
    "binarise",
    "braitenberg",
    "pso",
    "qnet",
    "qtable",
    "quantise",
    "sample_softmax",
    "softmax",
    "step_fitness",
]
