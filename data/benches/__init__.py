"""Bench files shipped with labrig (package data: ``*.toml``)."""
