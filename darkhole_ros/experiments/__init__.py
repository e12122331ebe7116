"""Experiments built on the cores: each is a function the scripts and tests call."""
