# Mug on a hanger: grasp a mug on its rim and hang it by the handle on the hanger's peg.
# Object parameters come from each family's "seen" range, fixed by the seed; poses are nominal
# (tasks.py randomises them per episode).
name: mug_on_hanger
task: mug_on_hanger
time_step: 0.002
objects:
  - name: mug
    family: mug
    seed: 0
    split: seen
    pose: {xyz: [0.55, -0.22, 0.0], rpy: [0.0, 0.0, 1.57]}
  - name: hanger
    family: hanger
    seed: 0
    split: seen
    fixed: true
    pose: {xyz: [0.62, 0.25, 0.0], rpy: [0.0, 0.0, 3.14159]}
