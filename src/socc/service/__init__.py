"""Control-system adapters: ``socc serve`` (the detector and SOCC on a live station over EPICS
PV Access) and ``socc ioc`` (socc's simulated station), per the contract docs/pv-interface.md.

The pure parts (configuration, channel names, pulse assembly, the station engine) import no
EPICS library; the PV layers (:mod:`.pvs`, :mod:`.serve`, :mod:`.ioc`) use p4p.
"""
