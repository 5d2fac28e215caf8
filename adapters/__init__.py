"""Adapters: the protocol, the built-in reference adapter, and plugin loading."""
