# SimSR_basic (Theorem 2): targets from the momentum-encoded next observation.
name: simsr_basic
huber_delta: 1.0
simsr_weight: 1.0
