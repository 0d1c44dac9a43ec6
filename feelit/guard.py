"""The controller-side force ceiling as `feelit probe` and `feelit demo` upload it (drivers.ur_guard)."""
from __future__ import annotations

from typing import Any

__all__ = ["controller_ceiling"]


def controller_ceiling(cfg: Any) -> float | None:
    """The controller-side force ceiling (N) to upload, None when ``safety.controller_guard`` is off;
    checks before anything connects that ur_rtde's control script is there to carry it."""
    if not cfg.safety.controller_guard:
        return None
    from drivers.ur_guard import GuardUnavailable, control_script_path

    try:
        control_script_path()
    except GuardUnavailable as e:
        raise ValueError(f"{e} (or set safety.controller_guard = false to run without the controller-side force "
                         f"ceiling)") from None
    return float(cfg.safety.controller_force_ceiling_n)
