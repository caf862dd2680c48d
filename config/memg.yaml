# SERL-OS-EF on the low-carbon multi-energy microgrid task (paper Section IV-E, Table XI; docs/memg.md).
# Read by serl-train (and, with the same names, by the ROS nodes):
#   SERL_ROS_MEMG_CSV=../shared/data/memg/concate_year.csv serl-train --config config/memg.yaml --run-dir runs/memg-s0
# Without SERL_ROS_MEMG_CSV the environment runs on the seeded SYNTHETIC year (labelled as such by serl-memg-eval).
# One episode is one day of 24 hourly steps, so a population evaluation costs 10 x 24 = 240 frames.
# This file's budget is a quick run: 24,000 frames = 1,000 episodes.
# Paper mode: 20,000 training episodes x 24 steps = 480,000 frames:
#   serl-train --config config/memg.yaml --set total_frames=480000 --set test_every=24000
# The test score logged during training is on random *training* days; the held-out figures of Table XI
# (all 125 test days) come from:  serl-memg-eval --policy runs/memg-s0 runs/memg-s1 runs/memg-s2
/**:
  ros__parameters:
    variant: serl_os_ef
    env_id: serl_ros/MEMG-v0
    seed: 0
    total_frames: 24000
    learning_starts: 2400
    population_size: 10
    elites: 2
    rb_rl_size: 50000
    rb_pop_size: 50000
    individual_buffer_size: 8000
    hidden_sizes: [256, 256]
    batch_size: 256
    k: 0.2
    beta: 0.25
    sigma: 0.01
    n_m: 256
    alpha_max: 1.5
    go_prob: 0.9
    go_steps: 100
    ppo_hidden: [64, 32]
    ppo_steps_per_update: 20
    ppo_minibatch: 5
    test_every: 2400
    test_episodes: 10
