"""rfasim: a simulator of cardiac radiofrequency catheter ablation.

Pipeline (one module per stage): config → geometry → placement (contact) → mesh →
flow → electro-thermal with cell death → lesion → report.
"""

__version__ = "0.1.0"
