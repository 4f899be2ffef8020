"""Shared pytest set-up: headless pygame for every rendering test."""

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
