"""Evaluation against ground truth: stereo (bad pixels), surfaces (accuracy/completeness), volumes (IoU)."""
