"""etdac: event-triggered dynamic average consensus (Xu, Duan, Wen, Sun).

Layers pass data forward: scenario -> HybridSystem -> HybridSolution ->
VerificationReport -> report.  No layer imports a later one.
"""

__version__ = "0.1.0"
