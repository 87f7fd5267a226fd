"""What machine a report ran on (every report records it the same way)."""
from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict:
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "system": platform.platform()}


def load_sentence(load: dict, withheld: bool = False) -> str:
    """A report's line about the machine while timing (``harness.timing.busy``'s summary)."""
    if not load.get("measured"):
        return "Machine load while timing: not measured (no /proc/stat)."
    share = 100 * load["others_share_max"]
    steal = load.get("steal_share_max")
    of_which = f", {100 * steal:.0f} points of it the hypervisor's steal" if steal and steal > 0.01 else ""
    if load["busy"]:
        return (f"**The machine was busy while timing**: others used up to {share:.0f} % of the "
                f"CPUs{of_which} (threshold {100 * load['threshold']:.0f} %), so the time ratios are not ratios "
                f"of shading cost alone" + ("; `--strict`: timings withheld." if withheld else "."))
    return (f"The machine was quiet while timing: others used at most {share:.1f} % of the CPUs"
            f"{of_which} (threshold {100 * load['threshold']:.0f} %).")
