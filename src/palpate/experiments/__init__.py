"""The thesis's experiments as data, and runners for single trials and sweeps."""

from palpate.experiments.trial import TrialResult, TrialSpec, run_session, run_trial

__all__ = ["TrialSpec", "TrialResult", "run_trial", "run_session"]
