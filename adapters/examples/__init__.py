"""Example external adapters: a C GGX behind the process protocol and the C ABI (see build.py)."""
