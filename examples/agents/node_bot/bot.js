// A marketsim process bot in JavaScript, Node's standard library only.
//
// The host (`agent: process`) writes one JSON message per line to our stdin and reads one
// JSON message per line from our stdout (protocol "marketsim-agent/1", docs/agents.md,
// "Process agents"). Print nothing else to stdout: notes go to stderr (the host's log file).
//
// The policy is the threshold rule of agents/rules.py, per cell:
//   keep_off = min(idle, SHARE * (orders_2 + orders_3))
//   ratio    = 1 - keep_off / idle        (1 where the cell has no idle driver)
// SHARE = 0 is always-accept. Put your own policy in policy().
"use strict";

const readline = require("node:readline");

const PROTOCOL = "marketsim-agent/1";
const SHARE = 0.5; // drivers kept option-off per waiting standard-paying order

let seat = null;

// The observation arrives as base64 of float32 little-endian values in C order (C, H, W).
function decode(text) {
  const bytes = Buffer.from(text, "base64");
  // Copy into an aligned buffer: a Float32Array cannot view a Buffer at an odd offset, and
  // the copy also fixes the byte order to the host's (little-endian on every Node platform).
  const values = new Float32Array(bytes.length / 4);
  for (let i = 0; i < values.length; i++) values[i] = bytes.readFloatLE(4 * i);
  return values;
}

// An action goes back the same way, as "action_b64" (a JSON list under "action" works too;
// it is slower to print and to parse).
function encode(ratios) {
  const bytes = Buffer.alloc(4 * ratios.length);
  ratios.forEach((r, i) => bytes.writeFloatLE(r, 4 * i));
  return bytes.toString("base64");
}

function makeSeat(init) {
  const [, height, width] = init.observation.shape;
  const channels = {};
  init.observation.channels.forEach((name, k) => (channels[name] = k));
  return {
    plane: (name) => channels[name] * height * width,
    cells: init.grid.cells.map(([row, col]) => row * width + col), // action index -> flat cell
    low: init.action.low,
    high: init.action.high,
  };
}

function policy(obs) {
  const at = (name, c) => obs[seat.plane(name) + c];
  return seat.cells.map((c) => {
    const idle = at("idle_on", c) + at("idle_off", c);
    if (idle <= 0) return 1.0;
    const keepOff = Math.min(idle, SHARE * (at("orders_2", c) + at("orders_3", c)));
    return 1.0 - keepOff / idle;
  });
}

function send(message) {
  process.stdout.write(JSON.stringify(message) + "\n");
}

const lines = readline.createInterface({ input: process.stdin });
lines.on("line", (line) => {
  const message = JSON.parse(line);
  switch (message.type) {
    case "init":
      if (message.protocol !== PROTOCOL) console.error(`unknown protocol ${message.protocol}`);
      seat = makeSeat(message);
      send({ type: "ready", protocol: PROTOCOL });
      break;
    case "act": {
      const ratios = policy(decode(message.obs)).map((r, i) =>
        Math.min(Math.max(r, seat.low[i]), seat.high[i]),
      );
      // "t" names the act answered: the host discards an answer to an earlier act
      send({ type: "action", t: message.t, action_b64: encode(ratios) });
      break;
    }
    case "close": // the match is over: exit now (the host kills a bot that lingers)
      lines.close();
      process.exit(0);
    default: // "begin", "end": a learning bot would reset or update here
      break;
  }
});
