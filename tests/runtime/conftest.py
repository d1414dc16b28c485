"""The shared tiny systems live in tests/conftest.py."""

from tests.conftest import make_system, smooth_chunks  # noqa: F401
