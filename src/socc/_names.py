"""Names the command line offers, kept here so that building its parser imports nothing heavy
(``socc --help`` in a fraction of a second); tests/test_cli.py checks them against the library."""

METHODS = ("physics", "subspace", "greybox", "loaded-q", "integral")        # socc.detect.METHODS
EVALUATORS = ("rule", "svm", "threshold")                        # sorted(socc.detect.EVALUATORS)
SCENARIOS = ("beam", "couplers", "day", "faults", "mixed", "nominal", "quench-ramp")  # sorted SCENARIOS
