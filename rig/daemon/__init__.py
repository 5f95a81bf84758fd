"""The rig daemon (`vlp-rig run`), its control client (`vlp-rig ctl`), systemd notification and
the simulated end-to-end demo (`vlp-rig demo`)."""
