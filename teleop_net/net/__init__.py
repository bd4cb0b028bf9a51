"""Network layer: key expressions, the msgpack codec, certificates, access control, and the
one module that imports zenoh (:mod:`teleop_net.net.transport`)."""
