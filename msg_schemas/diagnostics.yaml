name: diagnostics
kind: topic
topic: /diagnostics
type: diagnostic_msgs/msg/DiagnosticArray
version: 1
encoding: native
qos: {reliability: reliable, history: keep_last, depth: 10, durability: volatile}
publishers: [coordinator, evolution, rollout_worker, experience_filter, learner]
subscribers: [coordinator, any]
description: >-
  The ROS diagnostics convention (absolute name, not under the namespace). Every node publishes its own
  health at 1 Hz (the heartbeat the coordinator supervises); the coordinator also publishes its view of
  every node. The fields below describe each DiagnosticStatus entry; the codec does not encode this type
  (it is used as is).
message:
  $schema: http://json-schema.org/draft-04/schema#
  title: 'diagnostics: each DiagnosticStatus of status[]'
  type: object
  additionalProperties: false
  required: [name, level, message, hardware_id, values]
  properties:
    name:
      type: string
      minLength: 1
      description: '''serl_ros: <namespace>/<node name>'' for a node''s own heartbeat, ''serl_ros: <namespace>/coordinator/supervision/<node
        name>'' for the coordinator''s view of it (codec.status_name); an aggregator groups a run with startswith
        ''serl_ros: <namespace>/'''
    level:
      type: integer
      enum: [0, 1, 2, 3]
      description: 'DiagnosticStatus level: a heartbeat is OK, WARN while its node drops messages (for 10 s after
        the latest drop, the message naming its topic and reason), ERROR for a failed node or a failed checkpoint;
        a supervision entry is OK, or STALE for a node that is stale or missing'
    message:
      type: string
      description: a human-readable summary
    hardware_id:
      type: string
      description: the host the node runs on (the same across its restarts; its pid is the `pid` value); for a supervision
        entry, the coordinator's host
    values:
      type: array
      items:
        type: object
      description: 'key/value pairs (strings): generation, state, and the drop counters (DropCounter.as_dict)'
# The key/values of a node's heartbeat (its own DiagnosticStatus; not the coordinator's supervision entries,
# whose keys are `node` and `state`). A key in <angle brackets> is a word of the key itself (`drops
# /serl/rollouts wrong_length`). `from`: the roles that send it; `read_by`: the nodes that act on it (empty:
# for people and tools only). The coordinator and evolution read heartbeats through codec.read_heartbeat:
# a key not declared here, or a value not of its type, drops the heartbeat (counted as a drop on
# /diagnostics), so a decision never rests on a value nobody declared.
heartbeat:
  $schema: http://json-schema.org/draft-04/schema#
  title: the key/values of a node's heartbeat, each value parsed to its type
  type: object
  additionalProperties: false
  properties:
    role:
      enum: [coordinator, evolution, rollout_worker, experience_filter, learner]
      from: [any]
      read_by: [evolution]
      description: the node's role (evolution hands jobs to the nodes whose role is rollout_worker)
    state:
      type: string
      maxLength: 200
      from: [any]
      read_by: [coordinator, evolution]
      description: starting, ready, running, paused, stopping, done, failed, 'generation <g>' (evolution) or 'running
        <job id>' (a worker); a failed worker's jobs are given out again, the coordinator waits for 'generation
        <g>' to know a run_generation command arrived
    pid:
      type: integer
      minimum: 1
      from: [any]
      read_by: [coordinator, evolution]
      description: the process id; a new pid under the same name is a restarted node (its jobs are given out again;
        a new learner)
    matched:
      type: integer
      enum: [0, 1]
      from: [any]
      read_by: [coordinator, evolution]
      description: 1 once discovery is complete for every topic of the node (SerlNode.matched); the run starts when
        all are
    drops:
      type: integer
      minimum: 0
      from: [any]
      read_by: []
      description: messages dropped in all (malformed, stale, unsigned, oversized ...)
    refused_paths:
      type: integer
      minimum: 1
      from: [evolution, learner]
      read_by: []
      description: control commands refused for a checkpoint path outside the run directory
    generation:
      type: integer
      minimum: 0
      from: [coordinator, evolution]
      read_by: []
      description: the last generation finished
    frames:
      type: integer
      minimum: 0
      from: [coordinator, evolution, rollout_worker]
      read_by: []
      description: environment frames so far (a worker - the frames it has stepped)
    worker_restarts:
      type: integer
      minimum: 1
      from: [coordinator]
      read_by: []
      description: spawned rollout workers started again
    learner_restarts:
      type: integer
      minimum: 1
      from: [coordinator]
      read_by: []
      description: restores so far (a lost learner or a stalled run)
    checkpoint_failures:
      type: integer
      minimum: 1
      from: [coordinator]
      read_by: []
      description: checkpoints that could not be written
    workers:
      type: string
      maxLength: 4000
      from: [evolution]
      read_by: []
      description: the live rollout workers, comma separated
    workers_lost:
      type: string
      maxLength: 4000
      from: [evolution]
      read_by: []
      description: the rollout workers lost so far in the run (no heartbeat for worker_timeout), comma separated
    duplicate_results:
      type: integer
      minimum: 0
      from: [evolution]
      read_by: []
      description: late or repeated rollout results ignored
    jobs_resent:
      type: integer
      minimum: 0
      from: [evolution]
      read_by: []
      description: jobs sent again (job_retry, or a lost worker's jobs)
    data_resent:
      type: integer
      minimum: 0
      from: [evolution]
      read_by: []
      description: held results sent again on rollouts to the experience filter or the learner (data_retry)
    waiting:
      enum: ['', learner, filter]
      from: [evolution]
      read_by: [coordinator]
      description: the node whose answer evolution waits for (the coordinator's stall check)
    waiting_s:
      type: number
      minimum: 0
      from: [evolution]
      read_by: [coordinator]
      units: s
      description: how long evolution has waited for it
    total_updates:
      type: integer
      minimum: 0
      from: [learner]
      read_by: []
      description: TD3 updates so far
    rb_rl:
      type: integer
      minimum: 0
      from: [learner]
      read_by: []
      description: transitions in RB_rl
    rb_pop:
      type: integer
      minimum: 0
      from: [learner]
      read_by: []
      description: transitions in RB_pop
    owed:
      type: integer
      minimum: 0
      from: [learner]
      read_by: []
      description: updates owed (async mode - updates earned by frames and not yet run)
    mode:
      enum: [strict, async]
      from: [learner]
      read_by: []
      description: the learner's sync_mode
    resumed_generation:
      type: integer
      minimum: 0
      from: [learner]
      read_by: [coordinator]
      description: the generation of the checkpoint this learner process started from (a new learner must start
        from the restore's)
    waiting_data_s:
      type: number
      minimum: 0
      from: [learner]
      read_by: [coordinator, evolution]
      units: s
      description: how long a request has waited for the data it names (the coordinator's stall check; evolution
        sends what missing_data names again after data_retry)
    missing_data:
      type: string
      maxLength: 2000
      from: [learner]
      read_by: [evolution]
      description: the job ids (';'-separated, as many as fit) of the results a waiting request still lacks; empty
        when none
    idle_s:
      type: number
      minimum: 0
      from: [learner]
      read_by: [coordinator]
      units: s
      description: how long the learner has had no request in hand (the coordinator's stall check)
    chunks_by_threads:
      type: string
      maxLength: 400
      from: [learner]
      read_by: []
      description: 'async mode: update chunks run at each torch thread count (''<threads>:<chunks> ...'')'
    updates_since_report:
      type: integer
      minimum: 0
      from: [learner]
      read_by: []
      description: TD3 updates since the last report
    queued:
      type: integer
      minimum: 0
      from: [rollout_worker]
      read_by: []
      description: jobs waiting in the worker's queue
    jobs_done:
      type: integer
      minimum: 0
      from: [rollout_worker]
      read_by: []
      description: jobs run so far
    failure:
      type: string
      maxLength: 2000
      from: [rollout_worker]
      read_by: []
      description: why the worker failed (it exits 1 after its ERROR heartbeat)
    accepted:
      type: integer
      minimum: 0
      from: [experience_filter]
      read_by: []
      description: trajectories the filter kept so far
    rejected:
      type: integer
      minimum: 0
      from: [experience_filter]
      read_by: []
      description: trajectories the filter turned away so far
    run:
      type: string
      minLength: 16
      maxLength: 16
      from: [any]
      read_by: [coordinator, evolution]
      description: the run id of the signature (nodes/auth.py; checked before the heartbeat is read)
    mac:
      type: string
      minLength: 32
      maxLength: 32
      from: [any]
      read_by: [coordinator, evolution]
      description: HMAC-SHA256 of the heartbeat under the run key (nodes/auth.py)
  patternProperties:
    ^drops \S+ \S+$:
      title: drops <topic> <reason>
      type: integer
      minimum: 1
      from: [any]
      read_by: []
      description: messages dropped on one topic (full name) for one codec reason
    ^heartbeats \S+$:
      title: heartbeats <reason>
      type: integer
      minimum: 1
      from: [coordinator, evolution]
      read_by: []
      description: heartbeats ignored (unsigned, foreign_run, bad_mac)
    ^node \S+$:
      title: node <name>
      enum: [ok, stale, missing]
      from: [coordinator]
      read_by: []
      description: the coordinator's view of one node of the run
