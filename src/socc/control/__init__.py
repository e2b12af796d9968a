"""Set-point control: the SOCC law, its baselines, the limit finder and the closed loop."""

from .baselines import FixedLimiter, SlowWalk
from .limit_finder import LimitFinder
from .loop import POLICIES, ClosedLoop, LoopResult
from .socc import AuditRecord, SOCCController

__all__ = ["SOCCController", "AuditRecord", "FixedLimiter", "SlowWalk", "LimitFinder", "ClosedLoop",
           "LoopResult", "POLICIES"]
