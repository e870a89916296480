"""The paper's published numbers (Capodieci, Hart & Cabri, ALIFE 14), for comparison."""

from __future__ import annotations

TABLE_2: dict[str, dict[str, float]] = {
    "Type1": {"energy": 12.0, "avg_delta_s": 0.26},
    "Type2": {"energy": 15.0, "avg_delta_s": 0.21},
    "Type3": {"energy": 10.0, "avg_delta_s": 0.21},
    "Type4": {"energy": 12.0, "avg_delta_s": 0.33},
    "Type5": {"energy": 15.0, "avg_delta_s": 0.25},
    "SelfEx": {"energy": 10.11, "avg_delta_s": 0.38},
}
"""Table 2: EnC_tot and avgΔS per time interval, averaged over the creature."""

TABLE_2_SELFEX_STD: dict[str, float] = {"energy": 0.128, "avg_delta_s": 0.129}
"""σ over the paper's 10 SelfEx runs."""
