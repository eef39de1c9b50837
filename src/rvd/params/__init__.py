"""Parameters: the scenario, the loop, the estimator, the guards, every node's table; one validator."""
