"""etdac.verification: check Theorems 1 and 2 of the paper, and every step of their proofs, on a run.

>>> report = verify(solution, closed_loop)          # doctest: +SKIP
>>> report.require("thm2.min_interval_bound")       # doctest: +SKIP
"""

from .api import StreamVerifier, verify, verify_stream
from .stream import ScenarioLoop
from .context import VerifySettings
from .ids import CHECK_IDS, DEFAULT_REQUIRED, CheckId
from .report import SCHEMA_VERSION, RunCoverage, Table2Row, VerificationReport
from .result import CheckResult, Location, Status, Tolerance

__all__ = ["verify", "verify_stream", "StreamVerifier", "ScenarioLoop", "VerifySettings", "VerificationReport",
           "RunCoverage", "CheckResult", "Location", "Status", "Tolerance",
           "DEFAULT_REQUIRED", "CHECK_IDS", "CheckId", "SCHEMA_VERSION", "Table2Row"]
