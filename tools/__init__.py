"""Developer tools run from the repository root (``python -m tools.<name>``); not part of the
extension."""
