# Extra robustness experiments (examples), beyond SPEC section 6's table (which is built into
# jsnn/robustness.py as EXPERIMENTS). Run them with
#   python experiments/robustness.py --experiments-file experiments/configs/robustness_experiments.yaml
# or one of them by id: ... --experiments-file FILE --experiment hop-friction
# Keys: id, robot, kind (awgn | impulse | torso_mass | stiffness | friction | damping | gravity | actuator_gain),
# indices (noise kinds; SPEC section 5 observation order), c, p (impulse), episodes (15), episode_length (1000),
# physics {factor: value} (fixed physics under a noise sweep), noise {kind, indices, c, p} (fixed noise under a
# physics sweep), actuators (actuator_gain: which actuators; default all). A missing c / p takes SPEC's grid.
experiments:
  - id: hop-friction
    robot: hopper
    kind: friction
    c: [0.1, 0.2, 0.5, 0.8, 1.25, 2, 5]
  - id: hc-gravity
    robot: halfcheetah
    kind: gravity
    c: [0.25, 0.5, 0.8, 1.25, 1.5, 2]
  - id: hop-foot-motor
    robot: hopper
    kind: actuator_gain
    actuators: [2]
    c: [0, 0.25, 0.5, 0.75, 1.25, 1.5]
    description: foot motor weakened (0 = failed)
  # combined: AWGN on the top angular velocity of a Hopper with a 1.5x heavier torso
  - id: hop-awgn-top-vel-heavy
    robot: hopper
    kind: awgn
    indices: [7]
    physics: {torso_mass: 1.5}
  # combined: torso mass sweep under fixed impulse noise on the height sensor
  - id: hop-mass-impulse-height
    robot: hopper
    kind: torso_mass
    c: [0.5, 0.8, 1.25, 1.5, 2]
    noise: {kind: impulse, indices: [0], c: 10, p: 0.1}
