# A Python process bot (standard library only). Drop this folder into a ladder as it is.
agent: process
params:
  # `python` is the host's own interpreter. -S: no site-packages at start, which halves the
  # start (~45 against ~100 ms here); this bot needs only the standard library. Drop -S to
  # import installed packages (numpy, ...).
  command: [python, -S, bot.py]
