# Faults the drive rides out (hil demo --case rest --faults config/faults/degraded.yaml): the run
# completes with somewhat worse measures and the reactions counted in --json. docs/faults.md.
faults:
  seed: 1
  clock: plan          # start times in seconds from the moment both drivers are in closed loop
  schedule:
    - {kind: frame_loss, start: 1.0, duration: 2.0, rate: 0.1, burst: 2, direction: feedback}
    - {kind: delay, start: 3.0, duration: 1.0, delay: 0.004, jitter: 0.006, stamp: origin}
    - {kind: duplicate, start: 4.0, duration: 1.0, rate: 0.3}
    - {kind: encoder_noise, start: 0.0, angle_sigma: 0.001, counts_per_rev: 8192}
    - {kind: malformed, start: 0.0, rate: 50}
    - {kind: model_mismatch, start: 2.0, duration: 3.0, mass_scale: 1.5, inertia_scale: 1.5}
