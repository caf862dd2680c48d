name: jobs
kind: topic
topic: ~/jobs
type: std_msgs/msg/Float32MultiArray
version: 2
encoding: multiarray_json_header
max_bytes: 67108864
qos: {reliability: reliable, history: keep_all, depth: null, durability: volatile}
publishers: [evolution]
subscribers: [rollout_worker]
description: >-
  One rollout job: run `episodes` episodes of the actor whose flat parameters are in `params` and report
  them on `rollouts`. Each rollout worker has a jobs topic of its own, private to it (`~/jobs`:
  /serl/rollout_worker_1/jobs), so a job travels only to the worker it is for (version 1 sent every job
  to every worker on one topic: K workers on other machines cost K times the traffic). Evolution opens a
  worker's topic when it first hears the worker on /diagnostics. The job also names its worker (`worker`):
  a worker drops one addressed to another. The job id makes a result unique, so a reassigned or late
  duplicate result can be ignored.
message:
  $schema: http://json-schema.org/draft-04/schema#
  title: 'jobs: the JSON header in layout.dim[0].label'
  type: object
  additionalProperties: false
  required: [schema, v, job_id, generation, kind, index, episodes, noise, worker, seed, seed_generation]
  properties:
    schema:
      enum: [jobs]
      description: the contract's name
    v:
      enum: [2]
      description: the contract's version
    run:
      type: string
      maxLength: 16
      pattern: ^[0-9a-f]{16}$
      description: the run id of the run signature (nodes/auth.py); absent when signing is off
    mac:
      type: string
      maxLength: 32
      pattern: ^[0-9a-f]{32}$
      description: the run signature's MAC (nodes/auth.py); absent when signing is off
    job_id:
      type: string
      minLength: 1
      maxLength: 128
      description: unique id of this job (a reassigned job gets a new id); echoed on rollouts and kept
    generation:
      type: integer
      minimum: 0
      units: generations
      description: the generation this job belongs to
    kind:
      enum: [evaluate, opm_basic, opm_opposite, rl, rl_eval, test]
      description: 'what the episodes are for: evaluate (population fitness), opm_basic / opm_opposite (the two
        candidates of opposite-based proximal mutation), rl (the RL agent''s exploration episodes), rl_eval (the
        RL agent''s fitness), test (the champion''s test episodes)'
    index:
      type: integer
      minimum: 0
      description: the individual's index in the population (0 for the RL agent and tests)
    episodes:
      type: integer
      minimum: 1
      units: episodes
      description: how many episodes to run
    noise:
      type: number
      minimum: 0.0
      units: action units (standard deviation)
      description: Gaussian exploration noise added to the actions (0 for evaluations)
    worker:
      type: string
      minLength: 1
      maxLength: 128
      description: node name of the rollout worker this job is addressed to
    seed:
      type: integer
      minimum: 0
      description: the run's seed (episode seeds derive from it, never from the worker)
    seed_generation:
      type: integer
      minimum: 0
      units: generations
      description: the generation index used in the episode seeds (tests use their own counter)
segments:
  params:
    rows: 1
    columns: n_params
    units: float32 network parameters
    description: the actor's flat parameters (torch parameters_to_vector order)
