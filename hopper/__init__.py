"""hopper: soft particles clogging two-dimensional hoppers (Tao, Wilson & Weeks 2021).

The Python API (docs/python.md): :func:`simulate`, :func:`sweep`,
:func:`open_archive`, :func:`fit` (from :mod:`hopper.api`).  ``import hopper``
imports neither Warp nor h5py; the functions do when called.
"""

__version__ = "0.1.0"

from hopper.api import Archive, FinalState, Results, fit, make_config, open_archive, run_trials, simulate  # noqa: E402

__all__ = ["Archive", "FinalState", "Results", "fit", "make_config", "open_archive", "run_trials", "simulate", "sweep"]


def __getattr__(name: str):
    # `hopper.sweep` is the package hopper/sweep/, which makes itself callable as
    # hopper.api.sweep (a function of that name here would be replaced by the module
    # as soon as anything imports it); imported on first use, so import stays light.
    if name == "sweep":
        import importlib

        return importlib.import_module("hopper.sweep")
    raise AttributeError(f"module 'hopper' has no attribute {name!r}")
