"""A run's bag: writing it (for the recorder), reading, inspecting, plotting, re-scoring, repair.

Pure rosbags + numpy (+ matplotlib for the pictures): no ROS import, so the tools run on any
machine with the bag alone. The layering runs one way: definitions/writer/reader -> series
-> info/curves/trajectories/export/rescore/repair -> cli.
"""

from swarmlab.bag.errors import BagError, BagNotClosedError, MissingDataError
from swarmlab.bag.reader import Bag, open_bag
from swarmlab.bag.writer import BagWriter

__all__ = ["Bag", "BagError", "BagNotClosedError", "BagWriter", "MissingDataError", "open_bag"]
