# Parameters of the imitation_ros nodes, generated from imitation_ros/settings.py
# (ros2 run imitation_ros NODE --ros-args --params-file config/imitation.yaml).
# `/**` matches every node in any namespace; `-p name:=value` overrides it.
/**:
  ros__parameters:
    # min_subscribers: each node's own default (em_learner 0, mentor_tracker 1, mentor_sim 1, observer_agent 1)
    # every node of a run
    mode: "sync"
    seed: 0
    run: 0
    refit_every: 200
    map_file: ""
    slip: 0.1
    gamma: 0.99
    value_tol: 1.0e-10
    epsilon_start: 1.0
    epsilon_end: 0.05
    epsilon_half_life: 1000.0
    stale_after: 5.0
    observation_model: "exact"
    observation_noise: 0.0
    observation_dropout: 0.0
    observation_period: 1.0
    # recorder
    topics: ["map", "mentor/state", "mentor/pose", "mentor/observation", "observer/experience", "observer/pose", "learner/policy", "learner/dynamics", "learner/diagnostics", "mentor/diagnostics", "observer/diagnostics"]
    bag: ""
    chunk_size: 786432
    chunk_seconds: 1.0
    max_bag_size: 0
    max_bag_duration: 0.0
    max_total_size: 0
    compression: "none"
    run_config: ""
    depth: 10000
    discovery_period: 0.5
    drain_timeout: 2.0
    # em_learner
    model: "unfactored"
    n_states: 0
    n_actions: 4
    factoring_file: ""
    observer_policy: "imitate"
    plan_known: 3.0
    plan_support: 10
    em_n_iter: 2000
    em_tol: 1.0e-06
    tau_prior: 0.001
    pi_prior: 0.01
    em_init: "random"
    em_warm_start: true
    dynamics_every: 0
    evaluate: false
    max_step_jump: 100000
    checkpoint_path: ""
    checkpoint_every: 1
    observation_window: 0
    # mentor_sim
    t_max: 5000
    rate: 500.0
    wait_for_learner: true
    resend_after: 5.0
    exit_at_t_max: false
