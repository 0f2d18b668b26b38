"""The simulation from Python, without MAVLink: take off, fly a square corner, read the state."""

from mavquad.simulation import SimConfig, Simulation

sim = Simulation(SimConfig(controller="backstepping", sensors="noisy", seed=1))
sim.run_until(lambda s: s.estimate().position_ok, timeout_s=10.0)   # estimator ready
for step in (lambda: sim.fc.set_mode("GUIDED"), sim.fc.arm, lambda: sim.fc.takeoff(5.0)):
    result = step()
    assert result.ok, result.reason
sim.run_until(lambda s: s.truth().pos_nwu_m[2] > 4.9, timeout_s=20.0)
sim.fc.set_guided_target(pos_nwu_m=(10.0, -5.0, 5.0))              # NWU: 10 m N, 5 m E
sim.run_for(15.0)                                                   # simulated seconds
truth, est, tel = sim.truth(), sim.estimate(), sim.telemetry()
print(f"t={sim.t_s:.1f} s  mode {tel.mode}  armed {tel.armed}  controller {tel.controller}")
print("true position [m]:     ", [round(v, 2) for v in truth.pos_nwu_m])
print("estimated position [m]:", [round(v, 2) for v in est.pos_nwu_m])
