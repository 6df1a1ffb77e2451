"""rfasim: a simulator of cardiac radiofrequency catheter ablation.

Pipeline (one module per stage): config → geometry → placement (contact) → mesh →
flow → electro-thermal with cell death → lesion → report.
"""

__version__ = "0.1.0"

#: the Python API (rfasim.api), imported on first use so that ``import rfasim`` stays light
_API = ("Result", "load_scenario", "prepare", "run")


def __getattr__(name: str):
    if name in _API:
        from rfasim import api

        return getattr(api, name)
    raise AttributeError(f"module 'rfasim' has no attribute {name!r}")
