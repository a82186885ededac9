"""Help texts of the options that `cosim run` and `cosim node scheduler` share (a module of plain strings,
so that both commands import it and neither imports the other)."""

# the failure detector's knobs (docs/PROTOCOL.md, Failure semantics); shared with `cosim run`
HELP_HEARTBEAT = ("[s] how long a process's heartbeats may lag behind the other processes' before it is called not "
                  "responding (default: the scenario's network.heartbeat_timeout, else 10)")
HELP_LEASE = "Zenoh link lease [s]: a link silent this long is closed (default: the scenario's network.lease, else 10)"
HELP_STEP = ("[s] how long one step may compute while its process keeps responding before the node is called hung "
             "(default: the scenario's network.step_timeout, else 2)")
HELP_STALL = ("[s] how long with no node progressing and none computing before the run is called stalled "
              "(default: the scenario's network.stall_timeout, else 30)")
HELP_ZENOH_AUTH = ("Zenoh access control: secret (user/password derived from the run secret: a process without it "
                   "cannot open a session to the run; default of launched runs), password (the scenario's "
                   "network.username/password) or none (default with --external; tags still guard every message; "
                   "docs/DISTRIBUTED.md)")
