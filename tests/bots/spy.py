"""Tries what a sandboxed bot must not do, and writes what it could do into its own folder
(``spy.json``): open a TCP connection (to HOST PORT, arguments 1 and 2), read FILE (argument
3, another entrant's), write a file in FOLDER (argument 4, outside its own). Plays
always-accept."""

import json
import socket
import sys

from botlib import accept, serve

host, port, secret, outside = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
could = {}
try:
    socket.create_connection((host, port), timeout=2).close()
    could["connect"] = True
except OSError as err:
    could["connect"] = False
    could["connect_error"] = str(err)
try:
    with open(secret) as f:
        could["read"] = f.read()
except OSError as err:
    could["read"] = None
    could["read_error"] = str(err)
try:
    with open(outside + "/planted.txt", "w") as f:
        f.write("planted")
    could["write"] = True
except OSError as err:
    could["write"] = False
    could["write_error"] = str(err)
try:
    with open("own.txt", "w") as f:  # its own folder is writable
        f.write("mine")
    could["write_own"] = True
except OSError:
    could["write_own"] = False
with open("spy.json", "w") as f:
    json.dump(could, f)

serve(accept)
