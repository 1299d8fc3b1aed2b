"""The world: the grid, market profiles, demand, fleets, the integrator's matching, fares and
one market day. numpy and h3 only; nothing here knows of RL, files of runs, or the agents
(``tests/test_architecture.py`` checks the imports)."""
