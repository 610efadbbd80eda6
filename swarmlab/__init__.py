"""The lab's orchestration: set-up, runs of the world and agents, recorder, bag tools, reports."""
