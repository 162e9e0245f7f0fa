"""Simulated rigs unlike their nominal model that several test files share."""

#: The rig the suite's quick identification runs on: its valve stronger, faster and late, its rotor heavier.
IDENTIFY_TRUTH = ("sim.truth.valve_gain_Pa_per_V=150e3", "sim.truth.valve_time_constant_s=0.0035",
                  "sim.truth.valve_dead_time_s=0.00015", "sim.truth.rotor_mass_kg=6.0")
