"""Set-point control: the SOCC law (per cavity and per vector-sum station), the loaded-Q loop,
the baselines, the limit finder and the closed loop."""

from .baselines import FixedLimiter, SlowWalk
from .limit_finder import LimitFinder
from .loaded_q import LOOP_MODES, CouplerMove, LoadedQLoop
from .loop import POLICIES, ClosedLoop, LoopResult
from .socc import AuditRecord, SOCCController
from .station_law import StationAuditRecord, StationSOCC

__all__ = ["SOCCController", "AuditRecord", "FixedLimiter", "SlowWalk", "LimitFinder", "ClosedLoop",
           "LoopResult", "POLICIES", "StationSOCC", "StationAuditRecord", "LoadedQLoop", "CouplerMove", "LOOP_MODES"]
