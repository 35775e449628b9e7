# One node's complete state (issue 14), so that a restarted node goes on where it was.
# Published on <node>/checkpoint (reliable, transient local, depth 1) every
# graph.checkpoint_period s of simulated time and on a clean exit; a node started with
# graph.resume:=true restores the newest one it receives (docs/architecture.md,
# "Checkpoints and respawn"). The entries are the node's roles' get_state() values,
# flattened by ftc_ros.core.checkpoint.
std_msgs/Header header    # stamp = simulated time of `step`
int64 step                # the node's step counter when taken (the next step it computes)
string node               # the node's name
bool resumed              # true: sent right after a restore (data = what was restored)
string[] names            # entry names ("role/key")
uint32[] offsets          # entry i is data[offsets[i]:offsets[i + 1]]; len(names) + 1 values
float64[] data            # the numeric entries, flattened (row-major)
string meta               # JSON: each entry's dtype and shape, and the entries that are not
                          # numeric arrays (event specs, maps), by name
