"""A run's bag: writing it (for the recorder), reading, verifying, inspecting, plotting,
replaying as video, re-scoring, repair.

Pure rosbags + mcap + numpy (+ matplotlib for the pictures): no ROS import, so the tools run
on any machine with the bag alone. The layering runs one way: records (the MCAP format) ->
findings -> summary -> chunk -> scan -> formats -> verify -> reader -> series ->
info/curves/trajectories/replay/export/rescore; definitions -> writer -> repair; all -> cli.
"""

from swarmlab.bag.errors import (
    BagError,
    BagNotClosedError,
    DiskFullError,
    MissingDataError,
    NothingToDoError,
)
from swarmlab.bag.reader import Bag, open_bag
from swarmlab.bag.verify import Integrity, verify_bag
from swarmlab.bag.writer import BagWriter

__all__ = ["Bag", "BagError", "BagNotClosedError", "BagWriter", "DiskFullError", "Integrity",
           "MissingDataError", "NothingToDoError", "open_bag", "verify_bag"]
