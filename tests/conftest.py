"""Shared test setup: fixed hypothesis profile (no deadline: CI machines are slow and shared)."""
from pathlib import Path

from hypothesis import HealthCheck, settings

settings.register_profile("project", deadline=None, max_examples=200,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("project")

ROOT = Path(__file__).resolve().parents[1]
# Third-party maps: ../shared/data/ntp beside the checkout (CI lays shared/ there too).
SHARED_DATA = ROOT.parent / "shared" / "data" / "ntp"
assert SHARED_DATA.is_dir(), f"test maps not found at {SHARED_DATA} (shared/ must sit beside the checkout)"
