"""The capture stage: from footage (multi-view or one webcam) to a dataset (docs/capture.md)."""
