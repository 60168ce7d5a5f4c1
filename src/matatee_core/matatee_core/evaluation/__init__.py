"""Offline evaluation of a recorded run: error metrics against ground truth, re-localization of a
bag with any tracker, and the report."""
