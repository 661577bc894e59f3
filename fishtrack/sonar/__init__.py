"""Tritech Micron / SeaNet sonar: protocol codec, streaming parser, captures, driver,
emulator, scans and target contacts. Backend-neutral (numpy, pyserial)."""

from .ping import SonarPing as SonarPing
