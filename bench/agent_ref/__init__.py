"""Frozen copies of the agent code before the issue-9 speed-up (the baseline of
``python -m bench.agent_tick`` and of tests/test_agent_tick.py). Do not edit these files."""
