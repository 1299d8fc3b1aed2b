"""Calibration: a city's order and driver logs turned into a market profile
(``marketsim calibrate``), and synthetic logs to try it on (``marketsim synth-logs``).

Rooms: ``logs`` (reading and checking the CSV logs), ``options`` (what a calibration is asked
for and returns), ``area`` (which H3 cells), ``estimators`` (demand, OD, supply, trips),
``run`` (the whole calibration), ``summary`` (its report and output files), ``cli`` (the
verb), ``synthlogs`` (logs drawn from a profile). ``docs/calibration.md`` is the guide.
"""

from marketsim.calibration.area import Area, select_area
from marketsim.calibration.estimators import (
    estimate_demand,
    estimate_od,
    estimate_supply,
    estimate_trip_per_distance,
)
from marketsim.calibration.logs import CalibrationError
from marketsim.calibration.options import Calibration, CalibrationOptions
from marketsim.calibration.run import calibrate, platform_names
from marketsim.calibration.summary import summary_paths, summary_text, write_outputs

__all__ = [
    "Area",
    "Calibration",
    "CalibrationError",
    "CalibrationOptions",
    "calibrate",
    "estimate_demand",
    "estimate_od",
    "estimate_supply",
    "estimate_trip_per_distance",
    "platform_names",
    "select_area",
    "summary_paths",
    "summary_text",
    "write_outputs",
]
