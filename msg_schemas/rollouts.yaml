name: rollouts
kind: topic
topic: rollouts
type: std_msgs/msg/Float32MultiArray
version: 1
encoding: multiarray_json_header
max_bytes: 536870912
qos: {reliability: reliable, history: keep_all, depth: null, durability: volatile}
publishers: [rollout_worker, evolution]
subscribers: [evolution, experience_filter, learner]
description: >-
  The result of one job: every episode's return, length and truncation flag, and all transitions of
  all episodes of the job concatenated in episode order (T rows = the sum of lengths). Evolution sends a
  result it holds again (worker: evolution) to the experience filter or the learner when they lack it
  after data_retry seconds (its worker died before every reader had it).
message:
  $schema: http://json-schema.org/draft-04/schema#
  title: 'rollouts: the JSON header in layout.dim[0].label'
  type: object
  additionalProperties: false
  required: [schema, v, job_id, generation, kind, index, worker, returns, lengths, truncated]
  properties:
    schema:
      enum: [rollouts]
      description: the contract's name
    v:
      enum: [1]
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
      description: the job's id, as received on jobs
    generation:
      type: integer
      minimum: 0
      units: generations
      description: the job's generation, as received on jobs
    kind:
      enum: [evaluate, opm_basic, opm_opposite, rl, rl_eval, test]
      description: the job's kind, as received on jobs
    index:
      type: integer
      minimum: 0
      description: the job's individual index, as received on jobs
    worker:
      type: string
      minLength: 1
      maxLength: 128
      description: node name of the worker that ran the job, or evolution for a result it sends again
    returns:
      type: array
      items:
        type: number
      minItems: 1
      maxItems: 1000
      units: reward (undiscounted sum)
      description: the return of each episode, in order
    lengths:
      type: array
      items:
        type: integer
        minimum: 1
      minItems: 1
      maxItems: 1000
      units: steps
      description: the number of transitions of each episode, in order
    truncated:
      type: array
      items:
        type: boolean
      minItems: 1
      maxItems: 1000
      description: whether each episode ended by the time limit (true) rather than by termination
constraints:
  same_length: [[returns, lengths, truncated]]
  rows_sum: {T: lengths}
segments:
  obs:
    rows: T
    max_rows: 1000000
    columns: obs_dim
    units: observation units
    description: the observation of each transition
  act:
    rows: T
    max_rows: 1000000
    columns: act_dim
    units: action units
    description: the action taken (with exploration noise, as executed)
  rew:
    rows: T
    max_rows: 1000000
    columns: 1
    units: reward
    description: the reward of each transition
  next_obs:
    rows: T
    max_rows: 1000000
    columns: obs_dim
    units: observation units
    description: the observation after each transition
  done:
    rows: T
    max_rows: 1000000
    columns: 1
    units: 0/1 flag
    description: 1 where the episode terminated (not truncated) at this transition, else 0
