"""Shared test setup: fixed hypothesis profile (no deadline: CI machines are slow and shared)."""
from pathlib import Path

from hypothesis import HealthCheck, settings

settings.register_profile("project", deadline=None, max_examples=200,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("project")

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data" / "ntp"
