"""Configuration for sift (see fishtrack.config)."""

__all__: list[str] = []
