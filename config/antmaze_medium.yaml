# SERL-OS-EF on AntMaze_Medium-v5 with the paper's defaults (Tables III-IV). Read by serl-train (and, with the same names, by the ROS nodes):
#   serl-train --config config/antmaze_medium.yaml --set seed=1
# The paper does not state its frames budget in the text; 1 M frames with 10,000 learning starts follows
# ERL-Re2 and PDERL (docs/algorithm.md). Switch to the paper's -v4 environments with env_id.
/**:
  ros__parameters:
    variant: serl_os_ef
    env_id: AntMaze_Medium-v5
    seed: 0
    total_frames: 1000000
    learning_starts: 10000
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
    test_every: 10000
    test_episodes: 5
