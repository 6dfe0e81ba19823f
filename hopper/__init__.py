"""hopper: soft particles clogging two-dimensional hoppers (Tao, Wilson & Weeks 2021)."""

__version__ = "0.1.0"
