"""Context-aware safety analysis: segmentation, constraints, violations, vision, time to react."""
