"""Resource limits and physical ranges: every size, count and duration fpcontrol accepts.

One table, read by the design loader, the in-code constructors and the command line, and
documented in ``designs/README.md`` ("Limits"). Each limit is a stated maximum checked up
front with a one-line error, before anything is allocated or integrated; the few that are
estimates (rows of a ``simulate`` CSV) say so and can be lifted with an explicit flag.

The physical ranges are where the image model's numbers stay finite in double precision
with margin to spare: a mass of 5e-324 kg (a subnormal) makes ``F/m`` overflow to inf, a
10**400 integer cannot even become a float. The ranges are wide enough for a milligram
magnet and a thousand-tonne station; anything outside is a typo or a hostile file.
"""

from __future__ import annotations

__all__ = [
    "MAX_DESIGN_BYTES", "MAX_NESTING", "MAX_NAME_CHARS", "MAX_DESCRIPTION_CHARS", "MAX_MAGNETS",
    "MAX_SUPERCONDUCTORS", "MIN_POSITIVE", "RANGES", "MIN_SAMPLE_TIME_S", "MAX_SAMPLE_TIME_S",
    "MAX_DURATION_S", "MAX_RUN_SAMPLES", "MAX_MPC_HORIZON", "MAX_NMPC_HORIZON",
    "MAX_MPC_ITERATIONS", "MAX_NMPC_ITERATIONS", "MAX_NMPC_INTEGRATOR_STEPS", "MAX_DELAY_SAMPLES",
    "MAX_RUNS", "MAX_SEED", "MAX_WORKERS", "MAX_CHUNK", "MAX_OFFSET_MM", "MAX_ROTATION_DEG",
    "MAX_CSV_ROWS", "MESSAGE_CHARS",
    "range_of",
]

# ---------------------------------------------------------------------------- the file
#: Largest design file read, bytes (the shipped designs are under 10 kB).
MAX_DESIGN_BYTES = 1_000_000
#: Deepest nesting of tables and arrays in a design file (the schema needs 3).
MAX_NESTING = 8
#: Longest design, magnet or superconductor name, characters.
MAX_NAME_CHARS = 64
#: Longest ``description``, characters.
MAX_DESCRIPTION_CHARS = 4000
#: Most ``[[magnets]]`` and ``[[superconductors]]`` tables: the image model evaluates
#: magnets² × superconductors pairs at every right-hand side.
MAX_MAGNETS = 32
MAX_SUPERCONDUCTORS = 8

# ---------------------------------------------------------------------------- physics
#: Smallest value a key that must be ``> 0`` accepts, in the key's own unit, unless the key
#: has its own range below: quantities that are divided by stay far from underflow.
MIN_POSITIVE = 1e-12

#: Key -> (smallest, largest, unit) of magnitudes, in the key's unit. For vectors the range
#: applies to every entry's magnitude (positions, loads) or to the norm where stated in
#: ``designs/README.md``; for the inertia, to its principal moments.
RANGES = {
    "mass_kg": (1e-6, 1e9, "kg"),  # 1e9: a target heavy enough to stand for a fixed plane
    "inertia_kg_m2": (1e-15, 1e9, "kg*m^2"),
    "moment_Am2": (1e-9, 1e6, "A*m^2"),
    "surface_field_T": (1e-6, 10.0, "T"),
    "center_to_surface_m": (1e-5, 10.0, "m"),
    "voltage_V": (1e-9, 1e5, "V"),
    "loop_area_m2": (1e-9, 1e3, "m^2"),
    "turns": (1e-3, 1e7, "turns"),
    "resistance_ohm": (1e-9, 1e9, "ohm"),
    "current_limit_A": (1e-9, 1e5, "A"),
    "position_m": (0.0, 1e3, "m"),
    "point_m": (0.0, 1e3, "m"),
    "velocity_m_s": (0.0, 1e3, "m/s"),
    "angular_rate_rad_s": (0.0, 1e3, "rad/s"),
    "gravity_m_s2": (0.0, 1e3, "m/s^2"),
    "translational_damping_N_s_m": (0.0, 1e6, "N*s/m"),
    "rotational_damping_N_m_s_rad": (0.0, 1e6, "N*m*s/rad"),
    "external_force_N": (0.0, 1e6, "N"),
    "external_torque_N_m": (0.0, 1e6, "N*m"),
    "force_limit_N": (1e-9, 1e6, "N"),  # or 0: no actuator on that axis
    "torque_limit_N_m": (1e-9, 1e6, "N*m"),
    "sample_time_s": (1e-6, 10.0, "s"),  # = MIN_SAMPLE_TIME_S, MAX_SAMPLE_TIME_S
}

# ---------------------------------------------------------------------------- time and size
#: Controller sample times (``[control] sample_time_s``, ``simulate --sample-time``), s.
MIN_SAMPLE_TIME_S = 1e-6
MAX_SAMPLE_TIME_S = 10.0
#: Longest closed-loop run or free simulation (``duration_s``, ``simulate --duration``), s.
MAX_DURATION_S = 3600.0
#: Most controller samples in one closed-loop run (duration / sample time).
MAX_RUN_SAMPLES = 1_000_000
#: Prediction horizons, samples. Linear MPC builds (N·states)×(N·inputs) prediction
#: matrices: horizon 500 took 1.1 GB and 16 s to build for Table I, 1000 took 3.8 GB.
#: A nonlinear MPC RTI step at horizon 200 took 5 s.
MAX_MPC_HORIZON = 200
MAX_NMPC_HORIZON = 100
#: Solver iteration limits per step.
MAX_MPC_ITERATIONS = 1_000_000
MAX_NMPC_ITERATIONS = 10_000
#: RK4 steps per sample in the NMPC prediction.
MAX_NMPC_INTEGRATOR_STEPS = 100
#: Longest computation delay, samples.
MAX_DELAY_SAMPLES = 100
#: Most Monte Carlo runs (``[uncertainty] runs``, ``--runs``); campaigns with a store reach
#: this, an in-process run keeps every run's metrics in memory.
MAX_RUNS = 100_000_000
#: Most campaign worker processes on this machine (``--workers``) and items per chunk
#: (``--chunk``).
MAX_WORKERS = 256
MAX_CHUNK = 1_000_000
#: Largest seed (numpy's SeedSequence takes any non-negative integer; 64 bits is plenty).
MAX_SEED = 2**64 - 1
#: Largest ``--initial-offset`` (mm, per axis) and ``--initial-rotation`` (deg, per axis)
#: of ``simulate``: beyond them the integrator's absolute tolerance cannot be met.
MAX_OFFSET_MM = 1e4
MAX_ROTATION_DEG = 360.0
#: Rows of a ``simulate`` CSV before ``--allow-large`` is needed: about 0.2 GB in memory
#: (14 float64 columns) and 0.5 GB on disk.
MAX_CSV_ROWS = 2_000_000

# ---------------------------------------------------------------------------- messages
#: Characters of a value shown in an error message (longer values show shape and head).
MESSAGE_CHARS = 80


def range_of(key: str) -> tuple[float, float, str] | None:
    """The ``(smallest, largest, unit)`` range of a design key, or None.

    Parameters
    ----------
    key : str
        A design key with its unit suffix (``"mass_kg"``).
    """
    return RANGES.get(key)
