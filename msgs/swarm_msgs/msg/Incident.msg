# World -> recorder: what the world refused or noticed that is not part of a healthy run:
# rejected messages (with their reason), participants that joined the run's topics (an
# intruder on a robot's command topic, a second node named like the world), conflicting
# commands, robots lost. The first of each kind at once, then at most one a second with
# the count since the last.
# header.stamp: simulated time when it was noticed.
std_msgs/Header header
# The step the world was at.
uint64 step
# The topic concerned ("" for none), and who sent it or joined (a node's name, if known).
string topic
string sender
# A short key: rejected_<reason>, intruder, conflict, world_rival, lost, back.
string reason
# One line for people.
string detail
# How many of this (topic, reason) since the last Incident of it.
uint32 count
