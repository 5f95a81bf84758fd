"""Pure data models shared by every part of the rig: the room, the camera, a pose."""
