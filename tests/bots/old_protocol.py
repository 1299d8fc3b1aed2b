"""Answers init with another protocol version."""

from botlib import accept, serve

serve(accept, ready={"type": "ready", "protocol": "marketsim-agent/0"})
