"""The docs/extending.md tutorial's plugins for ccl-fleet: a strategy, a policy, a learner."""
