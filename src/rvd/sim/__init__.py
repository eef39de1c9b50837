"""The closed loop: command rules, safety, the estimator model, the compiled and Python loops,
one run of the plant, metrics."""
