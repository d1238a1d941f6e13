"""Every check id a verification report can contain, defined once.

The CLI validates ``--require`` against :data:`CHECK_IDS`, the report
template and JUnit output name checks by these ids, and
:meth:`VerificationReport.from_json` rejects a report naming any other.
"""

from __future__ import annotations

import enum


class CheckId(str, enum.Enum):
    """Stable identifiers of the checks (the value is what JSON and JUnit carry)."""

    FLOW_INEQUALITY = "thm1.flow_inequality"
    JUMP_NONINCREASE = "thm1.jump_nonincrease"
    INTEGRATED_BOUND = "thm1.integrated_bound"
    EQ17 = "proof.eq17"
    EQ18 = "proof.eq18"
    EQ19 = "proof.eq19"
    EQ20 = "proof.eq20"
    EQ21 = "proof.eq21"
    EQ22 = "proof.eq22"
    EQ23 = "proof.eq23"
    EQ24 = "proof.eq24"
    EQ25 = "proof.eq25"
    CONVERGENCE = "thm1.convergence"
    GAIN_CONVERGENCE = "thm1.gain_convergence"
    INVARIANTS = "thm1.invariants"
    MIN_INTERVAL_BOUND = "thm2.min_interval_bound"
    UNIFORM_OVER_TIME = "thm2.uniform_over_time"
    USER_MIN_INTERVAL = "user.min_interval"
    RUN_COMPLETE = "run.complete"


#: Every id, in report order.
CHECK_IDS = tuple(c.value for c in CheckId)

#: Checks a CLI run requires by default (``etdac verify --require`` adds to them, ``--require-only``
#: replaces them); ``run.complete`` so that a run that stopped early (budget, storm) never passes CI.
DEFAULT_REQUIRED = (CheckId.MIN_INTERVAL_BOUND.value, CheckId.INVARIANTS.value, CheckId.RUN_COMPLETE.value)

#: The proof steps (17)-(25), in order.
PROOF_STEP_IDS = tuple(f"proof.eq{k}" for k in range(17, 26))
