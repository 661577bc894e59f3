"""Following one fish through a user's video: the tracker's parts and ``fishtrack track``.

``fishtrack.tracking.cli`` is the ``fishtrack track VIDEO --box X Y W H --out DIR`` command.
"""
