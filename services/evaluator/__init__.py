"""The evaluator service: the cluster's periodic validation."""
