"""ctxlog: forensics for surgical-robot data logs.

Importing ``ctxlog`` loads nothing heavy (no cv2, rerun or typer); subpackages import what they use.
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
