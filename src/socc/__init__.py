"""socc: quench detection and Self-organized Critical Control for SRF cavities."""

from ._memory import keep_freed_memory
from .pulses import PulseBatch, concatenate
from .truth import Truth

__version__ = "0.1.0"
__all__ = ["PulseBatch", "Truth", "concatenate", "keep_freed_memory", "__version__"]
