"""Configuration for features (see fishtrack.config)."""

__all__: list[str] = []
