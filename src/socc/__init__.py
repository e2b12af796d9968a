"""socc: quench detection and Self-organized Critical Control for SRF cavities."""

from .pulses import PulseBatch, concatenate
from .truth import Truth

__version__ = "0.1.0"
__all__ = ["PulseBatch", "Truth", "concatenate", "__version__"]
