"""The control socket, shared by the daemon (`vlp-rig run`) and `vlp-rig track`.

`server.py` serves JSON lines on a Unix socket, `client.py` sends one request and reads its
answer, `poses.py` is the pose hub: subscribers that get every published pose.
"""
