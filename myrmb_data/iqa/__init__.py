"""IQA methods (registry, weights, implementations) and their evaluation on MyRMB."""
