"""Reference materials shared by the tests: every model, both sampling modes, anisotropic."""

MATERIALS = [
    {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05},
    {"model": "ggx", "alpha_u": 0.3, "alpha_v": 0.6, "sampling": "vndf"},
    {"model": "beckmann", "alpha_u": 0.3, "alpha_v": 0.1},
    {"model": "beckmann", "alpha_u": 0.2, "alpha_v": 0.4, "sampling": "vndf"},
    {"model": "blinn", "exponent_u": 10, "exponent_v": 100},
]
