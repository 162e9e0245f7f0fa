"""Where each number of the compiled tick lives: indices into its parameter and state arrays.

The tick's arithmetic (estimator, interlocks, control laws, limiter, frame) is a set of
numba kernels over two flat ``float64`` arrays, so the same code runs from the Python
loop on the real clock, from the compiled batch loop on the virtual clock, in replay and
in studies, and a tick allocates nothing:

* ``P`` (parameters): what the configuration and the operator's commands set — gains,
  limits, set point, mode. Python writes it between ticks (commands are applied at the
  start of a tick, on the loop thread); the kernels only read it.
* ``S`` (state): what the tick carries from one tick to the next — integrator, filters,
  counters, latched trips. Only the kernels write it (and ``reset`` paths in Python).

The names are module-level integers: numba freezes them into the compiled code as
constants, so ``P[P_KP]`` costs one load. Integers (modes, masks, counters) are stored as
floats; every one of them is far below 2**53.
"""
from __future__ import annotations

# --------------------------------------------------------------------------- parameters
(
    P_DT,              # nominal loop period, s
    P_MODE,            # Mode code: 0 passive, 1 manual, 2 active
    P_LAW,             # Law code: 0 pid, 1 observer
    P_OUTPUTS,         # 1: outputs follow the mode; 0: held in the safe state (armed, idle)
    P_SP_TARGET,       # requested gap set point, m
    P_RAMP,            # set-point ramp rate, m/s (<= 0: steps)
    P_PASSIVE_V,       # valve voltage in passive mode, V
    P_MANUAL_V,        # valve voltage in manual mode, V
    P_VMIN, P_VMAX,    # valve command clamp, V
    P_SLEW,            # valve command slew limit, V/s (<= 0: none)
    P_PUMP,            # pump output requested (1/0)
    P_SAFE_V,          # safe-state valve voltage, V
    P_SAFE_PUMP,       # safe-state pump output (1/0)
    # PID (gains per unit of scaled error: V per mm with P_SCALE = 1e3)
    P_KP, P_KI, P_KD,
    P_SCALE,           # error scale, 1/m (1e3: gains per mm)
    P_TAU_D,           # derivative filter time constant, s (0: none)
    P_AW,              # anti-windup: 0 conditional integration, 1 back-calculation
    P_TT,              # back-calculation tracking time, s
    # observer law
    P_OBS_H,           # gap the law was designed at, m
    P_OBS_K,           # film stiffness of the design, N/m
    P_OBS_G,           # dF/dp_s of the design, N/Pa (m^2)
    P_OBS_KSV,         # valve gain of the design, Pa/V
    P_OBS_N,           # observer state size
    P_OBS_DELAY,       # 1 when the design models one tick of output delay
    P_HANDOVER_S,      # decay time of the handover offset into active mode, s
    # estimator
    P_EST_MODE,        # 0 one chosen sensor, 1 plane-fit mean
    P_SENSOR,          # chosen sensor index 0..3
    P_STALE_TICKS,     # identical readings in a row that mark a probe stuck (0: off)
    P_DISAGREE_M,      # distance from the others' median that marks a probe unhealthy, m (<= 0: off)
    P_DRIFT_M,         # drift of a probe from its baseline against the others that votes it out, m (<= 0: off)
    P_DRIFT_TAU_S,     # low-pass time constant of the drift detector, s
    P_RAIL_V,          # a raw reading within this of its channel's rail counts as railed, V
    # interlocks
    P_MIN_GAP, P_MAX_GAP,         # gap limits, m
    P_MAX_P,                      # supply pressure limit, Pa
    P_MAX_TEMP,                   # inflow temperature limit, degC
    P_MIN_HEALTHY,                # fewest healthy gap probes
    P_MAX_LATE,                   # late ticks in a row that trip (0: off)
    P_LATE_THR,                   # a tick later than this is late, s (<= 0: only missed deadlines)
    P_LIMIT_TICKS,                # ticks beyond a gap/pressure/temperature limit before a trip
    P_WARN_GAP,                   # warning band inside the gap limits, m
    P_WARN_P_FRAC,                # warning above this fraction of the pressure limit
    P_MIN_P_RUN,                  # supply pressure below which a running pump counts as lost, Pa (<= 0: off)
    P_PUMP_GRACE_S,               # time after the pump is switched on before that check, s
    P_MAX_FAILED_READS,           # failed reads in a row that trip
    P_OBS_XMAX,                   # observer law: largest gap error its feedback acts on, m
    P_EST_BLEND_S,                # estimator: decay time of the offset that keeps a change of probes bumpless, s (<= 0: off)
    # an excitation added to the command (rigctl.control.excitation)
    P_EXC_N,                      # lines of the multisine (0: no excitation)
    P_EXC_T0,                     # its start, s (loop time)
    P_EXC_SEG,                    # length of one realization, s
    P_EXC_REAL,                   # realizations
    # the oscillation interlock (rigctl.control.oscillation)
    P_OSC_ACTION,                 # 0 off, 1 trip, 2 fall back to the passive bearing
    P_OSC_TAU,                    # averaging time of its figures, s
    P_OSC_FRACTION,               # limit cycle: fraction of the time the command is at a valve limit
    P_OSC_ENTRIES,                # ... and how often it enters one, 1/s
    P_OSC_RMS,                    # gap band oscillation: rms of the gap above P_OSC_BAND, m
    P_OSC_BAND,                   # corner of that band, Hz
    P_OSC_HP,                     # 5 slots: the band's high-pass biquad (b0, b1, b2, a1, a2) at P_DT
    _P_OSC_HP1, _P_OSC_HP2, _P_OSC_HP3, _P_OSC_HP4,
    P_MAX_STALL_S,                # two ticks' starts further apart than a period and this trip, s (<= 0: off)
    P_OBS_COV,                    # observer law: 1 when its design gives the filter's covariance
    P_OBS_TREND_S,                # observer law: low-pass of the load's rate carried through ticks without a reading, s
    N_P,
) = range(69)

# --------------------------------------------------------------------------- state
S_T_PREV = 0       # start of the previous tick, s (NaN before the first)
S_TICK = 1         # ticks since start
S_SP = 2           # ramped set point, m (NaN until the first tick)
S_LAST_V = 3       # valve voltage applied at the last tick, V
S_LAST_PUMP = 4    # pump output applied at the last tick (1/0)
S_HANDOVER = 5     # 1: the next active tick takes over from the applied voltage
S_OFFSET = 6       # observer law: handover offset, V (decays with P_HANDOVER_S)
S_PUMP_ON_T = 7    # time the pump was last switched on, s
# PID
S_I = 8            # integral term, V
S_PT = 9           # last proportional term, V
S_DT = 10          # last derivative term, V
S_E = 11           # last scaled error
S_MEAS = 12        # last scaled measurement
S_HAS_MEAS = 13    # 1 once S_MEAS holds a measurement
S_DFILT = 14       # filtered derivative of the scaled measurement, 1/s
S_ALPHA_DT = 15    # dt the derivative filter's alpha was computed for, s
S_ALPHA = 16       # that alpha
# estimator
S_MASK = 17        # health mask of the last tick (bit i: probe i+1 healthy)
S_VOTED = 18       # probes voted out by the drift detector (latched until reset)
S_FALLBACK = 19    # 1 while sensor mode falls back to the mean
S_BASE_SET = 20    # 1 once the drift detector's baselines are set
S_LAST_G = 21      # 4 slots: last reading of each probe, m
S_SAME = 25        # 4 slots: identical readings in a row
S_DEV = 29         # 4 slots: low-passed deviation of each probe from the plane of the others, m
S_BASE = 33        # 4 slots: baseline of that deviation, m
S_REASON = 37      # 4 slots: why each probe is unhealthy (ProbeFault code, 0 healthy)
# interlocks
S_STATE = 41       # SafetyState code
S_CAUSE = 42       # TripCause code of the latched trip (or of the warning)
S_CAUSE_VALUE = 43 # the value that tripped, SI
S_CAUSE_LIMIT = 44 # the limit it crossed, SI
S_LATE_COUNT = 45  # late ticks in a row
S_GAP_BAD = 46     # ticks in a row beyond the gap limits
S_P_BAD = 47       # ticks in a row beyond the pressure limit
S_T_BAD = 48       # ticks in a row beyond the temperature limit
S_FAILED_READS = 49  # failed reads in a row
S_EXT_CAUSE = 50   # TripCause an operator or the session asked for (0: none pending)
S_NEV = 51         # events waiting in the event buffer
S_EV_LOST = 52     # events that did not fit the buffer
S_WARN = 53        # WarningFlag bits of the last tick
S_SCRATCH = 54     # 4 slots of scratch for a kernel's temporaries
S_OBS_STARTED = 58 # 1 once the observer law's estimate has been started from a reading
S_OBS_Z = 59       # observer law: integral of its gap error while active, m s
S_EST_KEY = 60     # which probes the last gap estimate came from (-1: none; mask, or 16 + the chosen sensor)
S_EST_OFFSET = 61  # offset added to the gap estimate since the probes it comes from changed, m
S_EST_RAW = 62     # the last gap estimate without that offset, m
S_EXT_VALUE = 63   # the value and limit of a trip asked for by S_EXT_CAUSE (NaN: none)
S_EXT_LIMIT = 64
S_OSC_SAT = 65     # oscillation interlock: averaged fraction of ticks at a valve limit
S_OSC_RATE = 66    # ... averaged entries into a limit, 1/s
S_OSC_MS = 67      # ... averaged square of the gap's band above P_OSC_BAND, m^2
S_OSC_WAS = 68     # ... 1 when the last command was at a limit
S_OSC_Z = 69       # 2 slots: the band filter's state, m
S_OSC_ARMED = 71   # 1 while it watches (its figures are live)
S_OSC_FALLBACK = 72  # 1 from an oscillation until the loop has switched to passive mode
S_OSC_SIGN = 73    # the gap band's sign, with hysteresis (+1, -1; 0 before it leaves the dead band)
S_OSC_CROSS = 74   # averaged rate of its sign changes, 1/s
S_T_READ = 75      # start of the last tick that had a reading, s (NaN before the first)
S_OBS_COV = 76     # observer law: 1 while its covariance differs from the steady one (after ticks without a reading)
S_LOAD_PREV = 77   # observer law: the load estimate of the last reading, N (NaN: none yet)
S_LOAD_RATE = 78   # ... and its rate, low-passed over P_OBS_TREND_S, N/s
N_S = 79

#: Observer law's estimate, in its own array: gap error x (m), gap rate (m/s),
#: supply pressure (Pa), load (N), and the previous command (V) when it models a delay.
OBS_MAX = 5

# --------------------------------------------------------------------------- events
#: Columns of one row of the event buffer the kernels fill: kind, then up to five values.
EV_COLS = 6
EV_CAPACITY = 64
(
    EV_SAFETY,         # from state, to state, cause, value, limit
    EV_PROBE,          # probe index, healthy (1/0), ProbeFault code
    EV_FALLBACK,       # active (1/0), mask
    EV_OSCILLATION,    # the passive fallback on an oscillation: criterion (1 limit cycle, 2 gap band), value, limit
) = range(1, 5)
