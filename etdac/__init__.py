"""etdac: event-triggered dynamic average consensus (Xu, Duan, Wen, Sun).

Layers pass data forward: scenario -> HybridSystem -> HybridSolution ->
VerificationReport -> report.  No layer imports a later one.
"""

__version__ = "0.1.0"


def __getattr__(name: str):
    # ``etdac.load_run`` without importing CasADi and matplotlib on ``import etdac``
    if name == "load_run":
        from .results import load_run
        return load_run
    raise AttributeError(f"module 'etdac' has no attribute {name!r}")
