"""The entity tree of a cathlab recording: the one timeline and the entity paths every process logs to.

Names only (no rerun import): a reader of a recording, a test or a plot can use them without a sink.
"""

from __future__ import annotations

#: The one timeline every process logs on: simulated / run time in seconds (a duration).
TIMELINE = "sim_time"

MASTER_SETPOINT = "master/setpoint"                  #: mm, what the operator commands
SLAVE_SETPOINT_RECEIVED = "slave/setpoint_received"  #: mm, the setpoint the slave applies
SLAVE_ACTUAL_CARRIAGE = "slave/actual/carriage"      #: mm, true carriage position
SLAVE_ACTUAL_TIP = "slave/actual/tip"                #: mm, true tip position (backlash plant)
SLAVE_ERROR = "slave/error"                          #: mm, setpoint_received - carriage
SLAVE_CONTROL = "slave/control"                      #: N, axial PID output
SLAVE_DEADLINE_MISSES = "slave/deadline_misses"      #: count, cumulative
GAINS_KP = "gains/kp"                                #: N/mm, axial
GAINS_KI = "gains/ki"                                #: N/(mm s), axial
GAINS_KD = "gains/kd"                                #: N s/mm, axial
TUNER_REWARD = "tuner/reward"                        #: reward of the last tuning step
TUNER_EPSILON = "tuner/epsilon"                      #: exploration rate
TUNER_LOSS = "tuner/loss"                            #: training loss
LINK_LATENCY_MS = "link/latency_ms"                  #: ms, one-way setpoint latency
LINK_LOSS = "link/loss"                              #: fraction of setpoints lost
LINK_STALE_DROPS = "link/stale_drops"                #: count, cumulative
WORLD = "world"                                      #: 3D root (metres, world frame)
WORLD_CARRIAGE = "world/carriage"                    #: Transform3D of the carriage body
WORLD_CATHETER = "world/catheter"                    #: Transform3D of the roller / catheter
WORLD_TIP = "world/tip"                              #: Transform3D of the tip body
EVENTS = "events"                                    #: text logs: ``events/<role>``

#: Every time series of the tree, with its unit (for docs, tests and the blueprint).
SCALAR_ENTITIES: dict[str, str] = {
    MASTER_SETPOINT: "mm", SLAVE_SETPOINT_RECEIVED: "mm", SLAVE_ACTUAL_CARRIAGE: "mm",
    SLAVE_ACTUAL_TIP: "mm", SLAVE_ERROR: "mm", SLAVE_CONTROL: "N", SLAVE_DEADLINE_MISSES: "1",
    GAINS_KP: "N/mm", GAINS_KI: "N/(mm s)", GAINS_KD: "N s/mm", TUNER_REWARD: "1",
    TUNER_EPSILON: "1", TUNER_LOSS: "1", LINK_LATENCY_MS: "ms", LINK_LOSS: "1",
    LINK_STALE_DROPS: "1",
}
TRANSFORM_ENTITIES = (WORLD_CARRIAGE, WORLD_CATHETER, WORLD_TIP)

