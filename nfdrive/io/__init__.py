"""Logging and messaging: JSON messages and their schemas, MCAP recording and reading, Zenoh.

Shared by every robot kind: ``messages`` (encoding, channels, clocks, lifecycle, events, JSON
Schema building blocks), ``foxglove`` (Foxglove's schemas and message pieces), ``health`` (the
loop's health, which every tick carries), ``layouts`` (what a kind's log layout must do, both
ways), ``mcap_log`` (the recorder), ``mcap_read`` (reading a log of any kind, and recovering
one whose writer died), ``zenoh_link`` and ``zenoh_access`` (the daemon's session, key space
and roles). Each kind's own part is a package: ``planar`` (a mobile base) and ``arm``.
"""
