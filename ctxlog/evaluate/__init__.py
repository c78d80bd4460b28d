"""Evaluation: segmentation metrics, detection confusion tables, fault campaigns and reports.

May import ctxlog.faults, ctxlog.analysis and ctxlog.sim (see the layer contract in pyproject).
"""
