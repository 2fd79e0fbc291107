"""Replay of a log through the controller: bit-exact reproduction of what was commanded, and
what other settings or the other planner would have commanded on exactly these observations
(open loop); closed-loop re-simulation from a tick for logs of the simulator."""
