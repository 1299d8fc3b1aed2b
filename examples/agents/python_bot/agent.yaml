# A Python process bot (standard library only). Drop this folder into a ladder as it is.
agent: process
params:
  command: [python, bot.py]   # `python` is the host's own interpreter
