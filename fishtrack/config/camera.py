"""Configuration for camera (see fishtrack.config)."""

__all__: list[str] = []
