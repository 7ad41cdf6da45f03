// The web planner's page: live state from the web_planner node over a WebSocket, drawn on
// canvases, and waypoints planned with the mouse. Plain JavaScript, no library.
'use strict';

// Everything the page knows, exposed for tests and for the curious (window.planner).
const planner = {
  connected: false,
  hello: null,          // the node's first message: protocol version, limits, a
  state: null,          // the newest state snapshot
  received: 0,          // state snapshots received
  receiptTimes: [],     // performance.now() of the last snapshots [ms] (the update rate)
  latencies: [],        // odom received by the node -> snapshot here [s] (same machine)
  path: [],             // the reference path [[x, y], ...]
  pathVersion: -1,
  waypoints: [],        // the plan being edited [[x, y], ...] in odom [m]
  trail: [],            // past positions of h
  series: {},           // name -> [[t, value], ...] for the plots
  messages: [],         // answers of the node (results and errors)
  nextId: 1,
  view: {cx: 0, cy: 0, scale: 60, fitted: false},
};
window.planner = planner;

const PLOT_WINDOW = 60.0;   // seconds of history in the plots
const TRAIL_POINTS = 2000;  // points of the trail of h kept
const HIT_RADIUS = 9;       // pixels around a waypoint that grab it

const map = document.getElementById('map');
const mapContext = map.getContext('2d');
let socket = null;
let dragging = -1;          // index of the waypoint being dragged, -1 = none

// -- the connection -------------------------------------------------------------------

function connect() {
  socket = new WebSocket('ws://' + window.location.host + '/ws');
  socket.onopen = () => {
    planner.connected = true;
    setText('connection', 'connected');
  };
  socket.onclose = () => {
    planner.connected = false;
    setText('connection', 'disconnected (retrying)');
    window.setTimeout(connect, 1000);
  };
  socket.onmessage = (event) => receive(JSON.parse(event.data));
}

function send(message) {
  if (!socket || socket.readyState !== WebSocket.OPEN) {
    note('not connected: nothing sent', true);
    return;
  }
  message.id = planner.nextId++;
  socket.send(JSON.stringify(message));
}

function receive(message) {
  if (message.type === 'hello') {
    planner.hello = message;
    document.getElementById('speed').max = message.limits.max_speed;
  } else if (message.type === 'state') {
    onState(message);
  } else if (message.type === 'path') {
    planner.path = message.points;
    planner.pathVersion = message.version;
    if (!planner.view.fitted) fitView();
    drawMap();
  } else if (message.type === 'result') {
    note(message.request + ': ' + (message.ok ? 'ok' : 'failed') + ' - ' + message.message,
         !message.ok);
  } else if (message.type === 'error') {
    note('refused: ' + message.message, true);
  }
}

// -- live state -----------------------------------------------------------------------

function onState(state) {
  const now = performance.now();
  planner.state = state;
  planner.received += 1;
  planner.receiptTimes.push(now);
  while (planner.receiptTimes.length > 0 && now - planner.receiptTimes[0] > 2000) {
    planner.receiptTimes.shift();
  }
  if (state.odom) {
    planner.latencies.push(Date.now() / 1000 - state.odom.received_wall);
    if (planner.latencies.length > 1000) planner.latencies.shift();
    const t = state.odom.stamp;
    addSample('u', t, state.odom.u);
    addSample('w', t, state.odom.w);
    if (state.error !== null) addSample('error', t, state.error);
    if (state.velocity_reference) {
      addSample('u_c', t, state.velocity_reference.u);
      addSample('w_c', t, state.velocity_reference.w);
    }
    if (state.cmd_vel) {
      addSample('u_ref', t, state.cmd_vel.u);
      addSample('w_ref', t, state.cmd_vel.w);
    }
    if (state.force_estimate) {
      addSample('force_estimate', t, state.force_estimate.force);
      addSample('torque_estimate', t, state.force_estimate.torque);
    }
    if (state.disturbance) {
      addSample('force_true', t, state.disturbance.force);
      addSample('torque_true', t, state.disturbance.torque);
    }
    addTrail(state.h);
    setText('robot-pose', 'robot: x ' + state.odom.x.toFixed(3) + ' m, y ' +
            state.odom.y.toFixed(3) + ' m, heading ' + state.odom.yaw.toFixed(3) + ' rad');
    if (dragging < 0 && (!planner.view.fitted || !inView(state.odom.x, state.odom.y))) fitView();
  }
  setText('mode', state.mode);
  setText('execution', state.execution);
  setText('sim-time', state.time.toFixed(2));
  setText('update-rate', updateRate().toFixed(1));
  drawMap();
  drawPlots();
}

function updateRate() {
  const times = planner.receiptTimes;
  if (times.length < 2) return 0;
  return 1000 * (times.length - 1) / (times[times.length - 1] - times[0]);
}

function addSample(name, t, value) {
  const points = planner.series[name] || (planner.series[name] = []);
  if (points.length > 0 && t < points[points.length - 1][0]) points.length = 0; // time reset
  points.push([t, value]);
  while (points.length > 0 && t - points[0][0] > PLOT_WINDOW) points.shift();
}

function addTrail(h) {
  const trail = planner.trail;
  const last = trail[trail.length - 1];
  if (!last || Math.hypot(h[0] - last[0], h[1] - last[1]) > 0.005) trail.push(h);
  if (trail.length > TRAIL_POINTS) trail.shift();
}

// -- the map --------------------------------------------------------------------------

function toScreen(x, y) {
  const v = planner.view;
  return [map.width / 2 + (x - v.cx) * v.scale, map.height / 2 - (y - v.cy) * v.scale];
}

function toWorld(px, py) {
  const v = planner.view;
  return [v.cx + (px - map.width / 2) / v.scale, v.cy - (py - map.height / 2) / v.scale];
}
planner.toScreen = toScreen;
planner.toWorld = toWorld;

function inView(x, y) {
  const [px, py] = toScreen(x, y);
  return px > 20 && py > 20 && px < map.width - 20 && py < map.height - 20;
}

function fitView() {
  const points = planner.path.concat(planner.waypoints);
  if (planner.state && planner.state.odom) {
    points.push([planner.state.odom.x, planner.state.odom.y]);
  }
  if (points.length === 0) return;
  let [minX, minY, maxX, maxY] = [Infinity, Infinity, -Infinity, -Infinity];
  for (const [x, y] of points) {
    minX = Math.min(minX, x); maxX = Math.max(maxX, x);
    minY = Math.min(minY, y); maxY = Math.max(maxY, y);
  }
  const span = Math.max(maxX - minX, maxY - minY, 1.0) * 1.3;
  planner.view = {cx: (minX + maxX) / 2, cy: (minY + maxY) / 2,
                  scale: Math.min(map.width, map.height) / span, fitted: true};
}

function drawMap() {
  const c = mapContext;
  c.clearRect(0, 0, map.width, map.height);
  drawGrid(c);
  polyline(c, planner.path, '#90a4ae', 2);
  polyline(c, planner.trail, '#ef6c00', 1.5);
  // The plan being edited: a dashed line through numbered points.
  c.setLineDash([6, 4]);
  polyline(c, planner.waypoints, '#1565c0', 1.5);
  c.setLineDash([]);
  planner.waypoints.forEach(([x, y], index) => {
    const [px, py] = toScreen(x, y);
    c.fillStyle = index === dragging ? '#0d47a1' : '#1e88e5';
    c.beginPath(); c.arc(px, py, 6, 0, 2 * Math.PI); c.fill();
    c.fillStyle = '#000';
    c.fillText(String(index + 1), px + 8, py - 8);
  });
  const state = planner.state;
  if (state && state.h_d) dot(c, state.h_d, '#2e7d32', 5);
  if (state && state.odom) drawRobot(c, state.odom, state.h);
}

function drawGrid(c) {
  const step = niceStep(map.width / planner.view.scale / 8);
  const [x0, y1] = toWorld(0, 0);
  const [x1, y0] = toWorld(map.width, map.height);
  c.strokeStyle = '#eceff1'; c.fillStyle = '#90a4ae'; c.lineWidth = 1;
  c.font = '11px sans-serif';
  for (let x = Math.ceil(x0 / step) * step; x < x1; x += step) {
    const [px] = toScreen(x, 0);
    c.beginPath(); c.moveTo(px, 0); c.lineTo(px, map.height); c.stroke();
    c.fillText(x.toFixed(1), px + 2, map.height - 4);
  }
  for (let y = Math.ceil(y0 / step) * step; y < y1; y += step) {
    const [, py] = toScreen(0, y);
    c.beginPath(); c.moveTo(0, py); c.lineTo(map.width, py); c.stroke();
    c.fillText(y.toFixed(1), 2, py - 2);
  }
}

function drawRobot(c, odom, h) {
  const [px, py] = toScreen(odom.x, odom.y);
  const size = Math.max(8, 0.2 * planner.view.scale);
  c.save();
  c.translate(px, py);
  c.rotate(-odom.yaw);  // screen y points down
  c.fillStyle = 'rgba(198, 40, 40, 0.8)';
  c.beginPath();
  c.moveTo(size, 0); c.lineTo(-size * 0.6, size * 0.6); c.lineTo(-size * 0.6, -size * 0.6);
  c.closePath(); c.fill();
  c.restore();
  if (h) {
    const [hx, hy] = toScreen(h[0], h[1]);
    c.strokeStyle = '#c62828'; c.lineWidth = 1;
    c.beginPath(); c.moveTo(px, py); c.lineTo(hx, hy); c.stroke();
    dot(c, h, '#c62828', 3.5);
  }
}

function polyline(c, points, color, width) {
  if (points.length < 2) return;
  c.strokeStyle = color; c.lineWidth = width;
  c.beginPath();
  points.forEach(([x, y], index) => {
    const [px, py] = toScreen(x, y);
    if (index === 0) c.moveTo(px, py); else c.lineTo(px, py);
  });
  c.stroke();
}

function dot(c, point, color, radius) {
  const [px, py] = toScreen(point[0], point[1]);
  c.fillStyle = color;
  c.beginPath(); c.arc(px, py, radius, 0, 2 * Math.PI); c.fill();
}

function niceStep(raw) {
  const power = Math.pow(10, Math.floor(Math.log10(raw)));
  for (const m of [1, 2, 5, 10]) if (m * power >= raw) return m * power;
  return 10 * power;
}

// -- editing the plan with the mouse --------------------------------------------------

function mousePoint(event) {
  const box = map.getBoundingClientRect();
  return [(event.clientX - box.left) * map.width / box.width,
          (event.clientY - box.top) * map.height / box.height];
}

function hit(px, py) {
  return planner.waypoints.findIndex(([x, y]) => {
    const [wx, wy] = toScreen(x, y);
    return Math.hypot(wx - px, wy - py) <= HIT_RADIUS;
  });
}

map.addEventListener('mousedown', (event) => {
  if (event.button !== 0) return;
  const [px, py] = mousePoint(event);
  dragging = hit(px, py);
  if (dragging < 0) {
    const limit = planner.hello ? planner.hello.limits.max_waypoints : 100;
    if (planner.waypoints.length >= limit) {
      note('at most ' + limit + ' waypoints', true);
      return;
    }
    planner.waypoints.push(toWorld(px, py));
    dragging = planner.waypoints.length - 1;
  }
  updateWaypoints();
});
map.addEventListener('mousemove', (event) => {
  if (dragging < 0) return;
  const [px, py] = mousePoint(event);
  planner.waypoints[dragging] = toWorld(px, py);
  drawMap();
});
window.addEventListener('mouseup', () => {
  dragging = -1;
  drawMap();
});
map.addEventListener('contextmenu', (event) => {
  event.preventDefault();
  const [px, py] = mousePoint(event);
  const index = hit(px, py);
  if (index >= 0) planner.waypoints.splice(index, 1);
  updateWaypoints();
});

function updateWaypoints() {
  const count = planner.waypoints.length;
  setText('waypoint-count', count + (count === 1 ? ' waypoint' : ' waypoints'));
  drawMap();
}

// -- buttons --------------------------------------------------------------------------

function onClick(id, action) {
  document.getElementById(id).addEventListener('click', action);
}

function numberOf(id) {
  return Number(document.getElementById(id).value);
}

onClick('remove-last', () => { planner.waypoints.pop(); updateWaypoints(); });
onClick('clear-waypoints', () => { planner.waypoints = []; updateWaypoints(); });
onClick('run', () => {
  if (planner.waypoints.length === 0) {
    note('add waypoints on the map first', true);
    return;
  }
  send({type: 'run', waypoints: planner.waypoints, speed: numberOf('speed')});
});
onClick('stop', () => send({type: 'stop'}));
onClick('clear-plan', () => send({type: 'clear'}));
onClick('fit', () => { fitView(); drawMap(); });
onClick('push-apply', () => send({type: 'push', force: numberOf('push-force'),
                                  torque: numberOf('push-torque')}));
onClick('push-remove', () => send({type: 'push', force: 0, torque: 0}));

// -- plots ----------------------------------------------------------------------------

const PLOTS = {
  'error-plot': [['error', '|e| [m]', '#c62828']],
  'velocity-plot': [['u', 'u', '#1565c0'], ['u_c', 'u_c', '#64b5f6'],
                    ['u_ref', 'u_ref', '#0d47a1'], ['w', 'w', '#2e7d32'],
                    ['w_c', 'w_c', '#81c784'], ['w_ref', 'w_ref', '#1b5e20']],
  'force-plot': [['force_estimate', 'f estimate [N]', '#6a1b9a'],
                 ['force_true', 'f true [N]', '#ce93d8'],
                 ['torque_estimate', 'torque estimate [N m]', '#ef6c00'],
                 ['torque_true', 'torque true [N m]', '#ffcc80']],
};

function drawPlots() {
  for (const [id, lines] of Object.entries(PLOTS)) {
    drawPlot(document.getElementById(id), lines);
  }
}

function drawPlot(canvas, lines) {
  const c = canvas.getContext('2d');
  const [w, h, left] = [canvas.width, canvas.height, 48];
  c.clearRect(0, 0, w, h);
  const shown = lines.filter(([name]) => (planner.series[name] || []).length > 0);
  if (shown.length === 0) {
    c.fillStyle = '#90a4ae';
    c.fillText('no data', left, h / 2);
    return;
  }
  let [t0, t1, low, high] = [Infinity, -Infinity, Infinity, -Infinity];
  for (const [name] of shown) {
    for (const [t, v] of planner.series[name]) {
      t0 = Math.min(t0, t); t1 = Math.max(t1, t);
      low = Math.min(low, v); high = Math.max(high, v);
    }
  }
  t0 = Math.max(t0, t1 - PLOT_WINDOW);
  if (high - low < 1e-6) { low -= 0.5; high += 0.5; }
  const pad = 0.08 * (high - low);
  [low, high] = [low >= 0 ? Math.max(0, low - pad) : low - pad, high + pad];
  const x = (t) => left + (t - t0) / Math.max(t1 - t0, 1e-6) * (w - left - 4);
  const y = (v) => h - 14 - (v - low) / (high - low) * (h - 30);
  c.strokeStyle = '#cfd8dc'; c.lineWidth = 1;
  c.beginPath(); c.moveTo(left, 4); c.lineTo(left, h - 14); c.lineTo(w, h - 14); c.stroke();
  if (low < 0 && high > 0) {
    c.beginPath(); c.moveTo(left, y(0)); c.lineTo(w, y(0)); c.stroke();
  }
  c.fillStyle = '#546e7a'; c.font = '10px sans-serif';
  c.fillText(high.toPrecision(3), 2, 12);
  c.fillText(low.toPrecision(3), 2, h - 16);
  c.fillText(t0.toFixed(1) + ' s', left, h - 2);
  c.fillText(t1.toFixed(1) + ' s', w - 44, h - 2);
  let legend = left + 6;
  for (const [name, label, color] of shown) {
    c.strokeStyle = color; c.lineWidth = 1.5;
    c.beginPath();
    planner.series[name].forEach(([t, v], index) => {
      if (index === 0) c.moveTo(x(t), y(v)); else c.lineTo(x(t), y(v));
    });
    c.stroke();
    c.fillStyle = color;
    c.fillText(label, legend, 12);
    legend += c.measureText(label).width + 12;
  }
}

// -- small helpers --------------------------------------------------------------------

function setText(id, text) {
  document.getElementById(id).textContent = text;
}

function note(text, isError) {
  planner.messages.push({text: text, error: Boolean(isError)});
  const line = document.createElement('div');
  line.textContent = text;
  if (isError) line.className = 'error';
  const box = document.getElementById('messages');
  box.prepend(line);
  while (box.childNodes.length > 50) box.removeChild(box.lastChild);
}

drawMap();
drawPlots();
connect();
