"""The ops tests use the server fixtures of tests/server (the tiny bundle)."""

from tests.server.conftest import bundles  # noqa: F401 (a fixture)
