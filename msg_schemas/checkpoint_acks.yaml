name: checkpoint_acks
kind: topic
topic: checkpoint_acks
type: std_msgs/msg/String
version: 1
encoding: json_string
max_bytes: 65536
qos: {reliability: reliable, history: keep_all, depth: null, durability: volatile}
publishers: [evolution, learner]
subscribers: [coordinator]
description: A node's answer to a checkpoint or restore command on control.
message:
  $schema: http://json-schema.org/draft-04/schema#
  title: 'checkpoint_acks: the JSON object in data'
  type: object
  additionalProperties: false
  required: [schema, v, node, generation, path, ok, error]
  properties:
    schema:
      enum: [checkpoint_acks]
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
    node:
      type: string
      minLength: 1
      maxLength: 128
      description: the answering node's name
    generation:
      type: integer
      minimum: 0
      units: generations
      description: the checkpointed (or restored) generation, as in the command
    op:
      enum: [checkpoint, restore]
      description: which command this answers (checkpoint when absent)
    path:
      type: string
      maxLength: 4096
      description: the file written (empty when ok is false)
    ok:
      type: boolean
      description: true if the checkpoint file was written completely
    error:
      type: string
      maxLength: 4000
      description: what went wrong (empty when ok is true)
