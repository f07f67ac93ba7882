"""Test helpers: fixtures (registered as pytest plugins in tests/conftest.py) and plain functions."""
