# A JavaScript process bot (Node's standard library only). Drop this folder into a ladder.
agent: process
params:
  command: [node, bot.js]
