"""The synthetic catalogue: one twin for each dataset of the paper's Table I.

Each twin has the dataset's sensor, its kind of motion and environment, and ``ROUTES``
sequences: ``synthetic/<name>`` and ``synthetic/<name>/2``, ``/3``, each its own seed, so its own
route (loop phase, eccentricity, wobble), world layout and noise. A paper dataset has several
trajectories, and one sequence cannot tell an effect from the spread between them. Full
sequences run ``FULL_SECONDS``; ``synthetic_short/<name>`` is the first
``SHORT_SECONDS`` of the same data, for tests and quick looks. ``heldout/<name>``
(``heldout_short/<name>``: the first ``HELDOUT_SHORT_SECONDS``) are worlds,
motions and seeds kept out of every choice of defaults, to report on.
"""

from __future__ import annotations

from dataclasses import replace
from functools import partial

from lo_core.simulator.motion import MotionStyle
from lo_core.simulator.sensor_errors import GroundTruthErrors, ImuErrors, Vibration
from lo_core.simulator.source import SimulatedSequence, SimulationSpec
from lo_core.simulator.world import WorldStyle

FULL_SECONDS = 180.0
SHORT_SECONDS = 15.0
HELDOUT_SHORT_SECONDS = 30.0

CAMPUS = WorldStyle("campus", buildings=24, cars=12, poles=25, trees=25, bushes=30, rocks=15, corridor=4.0, band=45.0)
INDOOR = WorldStyle(
    "indoor", slope=0.0, hill_amplitude=0.01, rough_amplitude=0.005, rough_wavelength=(0.5, 1.5),
    corridor=1.6, band=8.0,
)
URBAN_ROAD = WorldStyle(
    "urban_road", slope=0.01, hill_amplitude=0.8, buildings=1.2, cars=4, poles=6, trees=18, bushes=6,
    corridor=6.0, band=60.0,
)
FOREST = WorldStyle(
    "forest", slope=0.02, hill_amplitude=1.5, hill_wavelength=(25.0, 60.0), rough_amplitude=0.08,
    trees=90, bushes=50, rocks=10, corridor=2.2, band=30.0,
)

HANDHELD = MotionStyle("handheld", speed=1.4, loop_radius=28.0, height=1.5, yaw_sway=0.12, yaw_sway_hz=0.45,
                       tilt=0.05, tilt_hz=0.9, bob=0.025, bob_hz=1.8)
AGGRESSIVE = MotionStyle("handheld", speed=1.8, loop_radius=28.0, height=1.5, yaw_sway=0.3, yaw_sway_hz=0.55,
                         tilt=0.12, tilt_hz=0.8, bob=0.04, bob_hz=1.9)
INDOOR_WALK = MotionStyle("handheld", speed=1.2, loop_radius=16.0, height=1.4, yaw_sway=0.12, yaw_sway_hz=0.5,
                          tilt=0.08, tilt_hz=0.9, bob=0.025, bob_hz=1.8)
BACKPACK = MotionStyle("handheld", speed=1.3, loop_radius=30.0, height=1.7, yaw_sway=0.06, yaw_sway_hz=0.4,
                       tilt=0.03, tilt_hz=0.9, bob=0.03, bob_hz=1.8)
ATV = MotionStyle("vehicle", speed=4.0, loop_radius=45.0, height=1.2, tilt=0.02, tilt_hz=0.7)
CAR = MotionStyle("vehicle", speed=10.0, loop_radius=150.0, height=1.9, tilt=0.008, tilt_hz=0.5)
TRAIL_ATV = MotionStyle("vehicle", speed=3.0, loop_radius=40.0, height=1.1, tilt=0.04, tilt_hz=0.9)

# ---------------------------------------------------------------------------- error models
# Version 4 (docs/simulator.md, "Version 4"): what each dataset's recording adds to the exact motion.
# Every number names its source; a quantity no source was found for is 0, which turns its model off
# (the vibration amplitudes, most clock offsets, most ground-truth noise): a 0 here means "unknown",
# never "measured to be perfect". Nothing here was chosen by looking at odometry results.

# Ouster sensors: "All lidar and IMU data shares a common timer with 10 ns precision" (Ouster
# firmware user manual, "Time Synchronization"): the internal IMU has no offset to the LiDAR, and its
# stamps are whole ticks of that timer.
OUSTER_TIMER_S = 10e-9


def _footsteps(motion: MotionStyle) -> Vibration:
    """A walker's footstep impacts, one per step of the twin's own gait (its bob, one per step).
    Impact amplitudes: no source found, so 0."""
    return Vibration("steps", step_hz=motion.bob_hz)


# a vehicle's engine and road vibration, 10-50 Hz (issue 14); amplitudes: no source found, so 0
ENGINE_AND_ROAD = Vibration("band")

# Ground-truth methods. The dataset's own description is quoted where its accuracy was not found.
# Newer College 2020/2021: "ICP matching against a laser scanner" map (evalio's dataset notes), one
# pose per scan; no accuracy found.
ICP_TO_SURVEY_MAP = GroundTruthErrors("ICP of each scan against a laser-scanner survey map")
# Hilti 2022: "A surveyor measured reference positions along every run, and three runs also carry a
# continuous reference trajectory" (the Hilti SLAM Challenge 2022 dataset card); no accuracy found.
HILTI_SURVEY = GroundTruthErrors("surveyed reference points; a continuous reference on three runs")
# Oxford Spires: trajectory registered to a "millimetre-accurate map from a terrestrial LiDAR scanner"
# (the dataset card); the trajectory's own accuracy: not found.
OXFORD_SPIRES_TLS = GroundTruthErrors("ICP of each scan against a terrestrial-laser-scanner map")
# Multi-Campus (MCD): poses "sampled from the continuous time ground truth at 0.1s interval", a
# B-spline fitted against "survey-grade prior maps" (mcdviral.github.io, Groundtruth): 10 Hz; its
# noise and the spline's smoothing: not stated.
MCD_SPLINE = GroundTruthErrors("continuous-time B-spline registered to a survey-grade prior map", rate_hz=10.0)
# HeLiPR: "filtering of an RTK-GNSS system" (evalio's dataset notes; Table I: INS fusion); accuracy
# and rate: not found.
HELIPR_INS = GroundTruthErrors("INS fusion (RTK-GNSS filtering)")
# Botanic Garden: each scan localised in a Leica RTC360 survey map whose registration "get[s] an
# accuracy of 11mm std. from Leica's report" (robot-pesg/BotanicGarden README, "Ground Truth Map").
# Taken as white position noise of 11 mm on each axis: a registration to a fixed map errs per scan, and
# no smoothing is described. The map's accuracy bounds the trajectory's from below; the localisation's
# own error and the rotation error were not found (0).
BOTANIC_GARDEN_MAP = GroundTruthErrors("scan-to-map localisation in a Leica RTC360 survey map", position_sigma_m=0.011)

NEWER_COLLEGE_IMU = dict(part="icm20948_ouster", stamp_resolution_s=OUSTER_TIMER_S)
TWIN_ERRORS: dict[str, tuple[ImuErrors, GroundTruthErrors]] = {
    "newer_college_2020": (ImuErrors(**NEWER_COLLEGE_IMU, vibration=_footsteps(HANDHELD)), ICP_TO_SURVEY_MAP),
    "newer_college_2021": (ImuErrors(**NEWER_COLLEGE_IMU, vibration=_footsteps(AGGRESSIVE)), ICP_TO_SURVEY_MAP),
    # Alphasense's BMI085 against the Hesai's clock: no offset or jitter found
    "hilti_2022": (ImuErrors("bmi085_alphasense", vibration=_footsteps(INDOOR_WALK)), HILTI_SURVEY),
    "oxford_spires": (ImuErrors("bmi085_alphasense", vibration=_footsteps(BACKPACK)), OXFORD_SPIRES_TLS),
    # the ATV's VN-100 against the Ouster's clock: no offset or jitter found
    "multi_campus": (ImuErrors("vn100", vibration=ENGINE_AND_ROAD), MCD_SPLINE),
    "helipr": (ImuErrors("mti300", vibration=ENGINE_AND_ROAD), HELIPR_INS),
    # the Xsens is hardware-triggered by the same board as the VLP-16, "synchronized ... to nanoseconds
    # accuracy" (robot-pesg/BotanicGarden README): offset and jitter 0
    "botanic_garden": (ImuErrors("mti680g", vibration=ENGINE_AND_ROAD), BOTANIC_GARDEN_MAP),
}


def _errors(dataset: str) -> dict:
    imu, ground_truth = TWIN_ERRORS[dataset]
    return {"imu_errors": imu, "gt_errors": ground_truth}


SPECS: list[SimulationSpec] = [
    SimulationSpec("campus_handheld_os1_64", "os1_64", "consumer", CAMPUS, HANDHELD, FULL_SECONDS, 101,
                   twin_of="newer_college_2020", **_errors("newer_college_2020"), description="handheld walk around a campus, OS1-64"),
    SimulationSpec("campus_aggressive_os0_128", "os0_128", "consumer", CAMPUS, AGGRESSIVE, FULL_SECONDS, 102,
                   twin_of="newer_college_2021", **_errors("newer_college_2021"), description="aggressive handheld motion on a campus, OS0-128"),
    SimulationSpec("indoor_handheld_xt32", "pandar_xt32", "consumer", INDOOR, INDOOR_WALK, FULL_SECONDS, 103,
                   twin_of="hilti_2022", **_errors("hilti_2022"), description="handheld through corridors and rooms, PandarXT-32"),
    SimulationSpec("campus_backpack_qt64", "pandar_qt64", "consumer", CAMPUS, BACKPACK, FULL_SECONDS, 104,
                   twin_of="oxford_spires", **_errors("oxford_spires"), description="backpack walk around a campus, Hesai QT64"),
    SimulationSpec("campus_atv_os1_128", "os1_128", "tactical", CAMPUS, ATV, FULL_SECONDS, 105,
                   twin_of="multi_campus", **_errors("multi_campus"), description="ATV on a campus, OS1-128, VN-200-grade IMU"),
    SimulationSpec("urban_road_car_os2_128", "os2_128", "tactical", URBAN_ROAD, CAR, FULL_SECONDS, 106,
                   twin_of="helipr", **_errors("helipr"), description="car on tree-lined urban roads, OS2-128, Xsens-grade IMU"),
    SimulationSpec("forest_trail_atv_vlp16", "vlp16", "tactical", FOREST, TRAIL_ATV, FULL_SECONDS, 107,
                   twin_of="botanic_garden", **_errors("botanic_garden"), description="ATV on an uneven forest trail, VLP-16"),
]

#: sequences per twin; route k (k >= 2) is named ``<name>/<k>`` and seeded ``ROUTE_SEED_STEP * (k - 1)``
#: above the twin's seed (clear of the held-out groups' 201-604)
ROUTES = 3
ROUTE_SEED_STEP = 1000


def route(spec: SimulationSpec, k: int) -> SimulationSpec:
    """Route ``k`` (1-based) of a twin: the twin itself for 1, else the same styles with another seed."""
    if k == 1:
        return spec
    return replace(spec, name=f"{spec.name}/{k}", seed=spec.seed + ROUTE_SEED_STEP * (k - 1))


#: every route of every twin, the twins' own first
TWIN_SPECS: list[SimulationSpec] = [route(spec, k) for spec in SPECS for k in range(1, ROUTES + 1)]

# ---------------------------------------------------------------------------- held out
# Worlds, motions and seeds that no default was chosen on: lo_core's defaults are fixed on the
# twins above, then reported on these (docs/benchmarks.md, "Held-out worlds"). Do not tune on them.
# Seeds 201-204 were looked at while lo_core was being fixed (issue 13's notes); these are new.

VILLAGE = WorldStyle(
    "village", slope=0.02, hill_amplitude=1.2, hill_wavelength=(40.0, 90.0), rough_amplitude=0.05,
    buildings=10, cars=6, poles=10, trees=14, bushes=12, corridor=3.5, band=35.0,
)
PARKING_LOT = WorldStyle(
    "parking_lot", slope=0.005, hill_amplitude=0.05, rough_amplitude=0.02, rough_wavelength=(1.0, 4.0),
    buildings=0.5, trees=3, bushes=3, corridor=3.5, band=45.0,
)
HIGHWAY = WorldStyle(
    "highway", slope=0.01, hill_amplitude=3.0, hill_wavelength=(150.0, 400.0), rough_amplitude=0.02,
    poles=1.0, trees=4, bushes=3, corridor=6.5, band=60.0,
)

VILLAGE_CAR = MotionStyle("vehicle", speed=6.0, loop_radius=90.0, height=1.9, tilt=0.01, tilt_hz=0.6)
VILLAGE_WALK = MotionStyle("handheld", speed=1.5, loop_radius=35.0, height=1.5, yaw_sway=0.25, yaw_sway_hz=0.6,
                           tilt=0.1, tilt_hz=0.85, bob=0.035, bob_hz=1.9)
PARKING_CAR = MotionStyle("vehicle", speed=3.0, loop_radius=25.0, height=1.7, tilt=0.006, tilt_hz=0.5)
HIGHWAY_CAR = MotionStyle("vehicle", speed=20.0, loop_radius=450.0, height=1.8, tilt=0.006, tilt_hz=0.4)

def _errors_like(dataset: str, walker: MotionStyle | None = None, vehicle: bool = False) -> dict:
    """A held-out world's error models: those of the twin whose LiDAR, IMU grade and platform it
    shares (cars with a tactical IMU: HeLiPR's; the XT32 with a consumer IMU: Hilti's BMI085, shaken as
    a vehicle; the OS0 walker: Newer College 2021's, stepping at its own gait)."""
    imu, ground_truth = TWIN_ERRORS[dataset]
    if walker is not None:
        imu = replace(imu, vibration=_footsteps(walker))
    if vehicle:
        imu = replace(imu, vibration=ENGINE_AND_ROAD)
    return {"imu_errors": imu, "gt_errors": ground_truth}


HELDOUT_SPECS: list[SimulationSpec] = [
    SimulationSpec("village_car_os1_64", "os1_64", "tactical", VILLAGE, VILLAGE_CAR, FULL_SECONDS, 301,
                   **_errors_like("helipr"), description="car at 6 m/s through a hilly village of gabled houses, fences and trees, OS1-64"),
    SimulationSpec("village_walk_os0_128", "os0_128", "consumer", VILLAGE, VILLAGE_WALK, FULL_SECONDS, 302,
                   **_errors_like("newer_college_2021", VILLAGE_WALK), description="brisk handheld walk through a hilly village, OS0-128"),
    SimulationSpec("parking_lot_car_xt32", "pandar_xt32", "consumer", PARKING_LOT, PARKING_CAR, FULL_SECONDS, 303,
                   **_errors_like("hilti_2022", vehicle=True), description="car circling a flat parking lot of parked rows and lamp posts, PandarXT-32"),
    SimulationSpec("highway_car_os2_128", "os2_128", "tactical", HIGHWAY, HIGHWAY_CAR, FULL_SECONDS, 304,
                   **_errors_like("helipr"), description="car at 20 m/s (2 m per scan) on a motorway with guard rails and noise barriers, OS2-128"),
]

# The same worlds and motions with other seeds: ``heldout`` (301-304) was reported once, after the
# defaults were fixed; ``heldout_dev`` (201-204) is what was looked at while fixing lo_core, for
# diagnosis; ``heldout_fresh`` (401-404) is for reporting changes made after ``heldout`` was seen,
# ``heldout_fresh2`` (501-504) for changes made after ``heldout_fresh`` was, and ``heldout_fresh3``
# (601-604) for changes made after ``heldout_fresh2`` was (the first step of issue 13).
HELDOUT_GROUPS = {"heldout": 0, "heldout_dev": -100, "heldout_fresh": 100, "heldout_fresh2": 200,
                  "heldout_fresh3": 300}


def synthetic_sequences() -> dict[str, partial]:
    """Catalogue provider: full sequences and their short slices."""
    entries = {}
    for spec in TWIN_SPECS:
        entries[f"synthetic/{spec.name}"] = partial(SimulatedSequence, spec, "synthetic")
        entries[f"synthetic_short/{spec.name}"] = partial(
            SimulatedSequence, spec.with_duration(SHORT_SECONDS), "synthetic_short"
        )
        # the control: each twin without the error models of docs/simulator.md
        ideal = replace(spec, ideal=True)
        entries[f"synthetic_ideal/{spec.name}"] = partial(SimulatedSequence, ideal, "synthetic_ideal")
        entries[f"synthetic_ideal_short/{spec.name}"] = partial(
            SimulatedSequence, ideal.with_duration(SHORT_SECONDS), "synthetic_ideal_short"
        )
    for group, seed_offset in HELDOUT_GROUPS.items():
        for spec in HELDOUT_SPECS:
            spec = replace(spec, seed=spec.seed + seed_offset)
            entries[f"{group}/{spec.name}"] = partial(SimulatedSequence, spec, group)
            entries[f"{group}_short/{spec.name}"] = partial(
                SimulatedSequence, spec.with_duration(HELDOUT_SHORT_SECONDS), f"{group}_short"
            )
    return entries
