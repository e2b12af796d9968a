"""Cavity physics: parameters, the baseband model, quenches and the RF station simulator."""

from .faults import FAULT_KINDS, Fault, random_fault
from .mechanics import lorentz_detuning
from .model import (
    decay_response,
    eigenvalues,
    fill_response,
    half_bandwidth,
    simulate_cavity,
    state_space,
    steady_state,
)
from .parameters import TESLA, TESLA_MODES, CavityParameters, MechanicalMode, PulseTiming, QuenchParameters
from .station import LABELS, PulseRecord, Station, StationConfig, label_from_q0

__all__ = [
    "CavityParameters", "MechanicalMode", "PulseTiming", "QuenchParameters", "TESLA", "TESLA_MODES",
    "half_bandwidth", "state_space", "eigenvalues", "simulate_cavity", "fill_response",
    "decay_response", "steady_state", "lorentz_detuning",
    "Fault", "FAULT_KINDS", "random_fault",
    "Station", "StationConfig", "PulseRecord", "label_from_q0", "LABELS",
]
