"""The pure core: numpy and scipy only, no I/O (tests/test_layers.py)."""
