"""Configuration for fusion (see fishtrack.config)."""

__all__: list[str] = []
