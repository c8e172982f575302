// The avatar web client: one session, drawn on a canvas with its alpha, speech through Web Audio.
// Protocol: docs/protocol.md (a 36-byte little-endian header, then RGBA or PCM s16le).
// No build step: a plain ES module the server serves at /web/app.js.

const $ = (id) => document.getElementById(id);
const HEADER = 36;
const VIDEO = 1, AUDIO = 2;

const app = {
  ws: null, session: null, avatar: null, fps: 25, format: null,
  framesDrawn: 0, frameTimes: [], serverDropped: 0, clientGaps: 0, lastPts: null,
  sayTimes: new Map(), requestIds: new Map(), speaking: null, ttffMs: null,
  audio: null, nextAudioTime: 0, errors: [], closed: null, retries: 0,
  mic: null, liveUid: null, audioChunks: new Map(), lastAlignment: null,
  chosenStyle: null, lastStyle: null,
};
window.avatarApp = app;  // for tests and the curious

function show(id, text) { $(id).textContent = text; }

// app.ws is the control channel: the WebSocket, or the WebRTC data channel (same messages).
function isOpen() {
  return Boolean(app.ws) && (app.ws.readyState === WebSocket.OPEN || app.ws.readyState === "open");
}

function fail(message) {
  app.errors.push(String(message));
  show("error", String(message));
}

function authHeaders() {
  const key = $("key").value.trim();
  return key ? { Authorization: `Bearer ${key}` } : {};
}

async function api(method, path, body) {
  const init = { method, headers: { ...authHeaders() } };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const response = await fetch(path, init);
  const data = response.headers.get("content-type")?.includes("json") ? await response.json() : {};
  if (!response.ok) {
    const e = data.error || { code: `http_${response.status}`, message: response.statusText };
    const error = new Error(`${e.code}: ${e.message}`);
    error.status = response.status;
    throw error;
  }
  return data;
}

// Which video format to ask for: a live WebM (VP8/VP9 with alpha) through MediaSource when both
// the server and this browser can, else raw RGBA drawn with putImageData. ?format=rgba (or
// webm-vp8, webm-vp9) in the page's URL asks for one.
const MIME = { "webm-vp8": 'video/webm; codecs="vp8"', "webm-vp9": 'video/webm; codecs="vp9"',
               "mp4-h264-packed": 'video/mp4; codecs="avc1.42C01E"' };
const PREFERENCE = ["webm-vp8", "webm-vp9", "mp4-h264-packed"];

function chooseFormat(offered) {
  offered = offered || ["rgba"];
  const gl = Boolean(document.createElement("canvas").getContext("webgl"));
  const can = (f) => f === "rgba" || ((f !== "mp4-h264-packed" || gl)
                                      && Boolean(window.MediaSource?.isTypeSupported?.(MIME[f])));
  const asked = new URLSearchParams(location.search).get("format");
  const pick = asked && offered.includes(asked) && can(asked) ? asked
    : PREFERENCE.find((f) => offered.includes(f) && can(f)) || "rgba";
  const how = { rgba: "raw RGBA, canvas putImageData",
                "mp4-h264-packed": "MediaSource H.264, matte unpacked in a WebGL shader" }[pick]
    || "MediaSource, <video> with alpha";
  const decodable = offered.filter(can).join(", ");
  return { pick, note: `${pick} (${how}); this browser can play: ${decodable}` };
}

// The encoded path: every video message's payload is the next bytes of one WebM stream.
const mse = { source: null, buffer: null, queue: [] };

function startMse(format) {
  const video = $("video");
  mse.queue = [];
  mse.buffer = null;
  mse.source = new MediaSource();
  video.src = URL.createObjectURL(mse.source);
  mse.source.addEventListener("sourceopen", () => {
    mse.buffer = mse.source.addSourceBuffer(MIME[format]);
    mse.buffer.addEventListener("updateend", () => { keepLive(); feedMse(); });
    feedMse();
  }, { once: true });
  $("avatar").hidden = true;
  const packed = format === "mp4-h264-packed";
  video.hidden = packed;
  $("packed").hidden = !packed;
  if (packed) startUnpacking(video);
}

// H.264 has no alpha: each picture is the colour, then the matte as grey, side by side.
const UNPACK = `precision mediump float; varying vec2 uv; uniform sampler2D picture;
void main() {
  vec3 colour = texture2D(picture, vec2(uv.x * 0.5, uv.y)).rgb;
  float matte = texture2D(picture, vec2(0.5 + uv.x * 0.5, uv.y)).r;
  gl_FragColor = vec4(colour, matte);
}`;
const QUAD = `attribute vec2 at; varying vec2 uv;
void main() { uv = vec2((at.x + 1.0) * 0.5, (1.0 - at.y) * 0.5); gl_Position = vec4(at, 0, 1); }`;

function startUnpacking(video) {
  const canvas = $("packed");
  const gl = canvas.getContext("webgl", { premultipliedAlpha: false, preserveDrawingBuffer: true });
  const shader = (type, text) => {
    const s = gl.createShader(type);
    gl.shaderSource(s, text);
    gl.compileShader(s);
    return s;
  };
  const program = gl.createProgram();
  gl.attachShader(program, shader(gl.VERTEX_SHADER, QUAD));
  gl.attachShader(program, shader(gl.FRAGMENT_SHADER, UNPACK));
  gl.linkProgram(program);
  gl.useProgram(program);
  gl.bindBuffer(gl.ARRAY_BUFFER, gl.createBuffer());
  gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-1, -1, 1, -1, -1, 1, 1, 1]), gl.STATIC_DRAW);
  const at = gl.getAttribLocation(program, "at");
  gl.enableVertexAttribArray(at);
  gl.vertexAttribPointer(at, 2, gl.FLOAT, false, 0, 0);
  gl.bindTexture(gl.TEXTURE_2D, gl.createTexture());
  for (const [k, v] of [[gl.TEXTURE_MIN_FILTER, gl.LINEAR], [gl.TEXTURE_MAG_FILTER, gl.LINEAR],
                        [gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE], [gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE]]) {
    gl.texParameteri(gl.TEXTURE_2D, k, v);
  }
  const draw = () => {
    if (video.readyState >= 2) {
      if (canvas.width !== video.videoWidth / 2) {
        canvas.width = video.videoWidth / 2;
        canvas.height = video.videoHeight;
        gl.viewport(0, 0, canvas.width, canvas.height);
      }
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGB, gl.RGB, gl.UNSIGNED_BYTE, video);
      gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
    }
    if (!$("packed").hidden) requestAnimationFrame(draw);
  };
  requestAnimationFrame(draw);
}

function feedMse() {
  const sb = mse.buffer;
  if (!sb || sb.updating || !mse.queue.length) return;
  const size = mse.queue.reduce((n, c) => n + c.byteLength, 0);
  const all = new Uint8Array(size);
  let at = 0;
  for (const c of mse.queue) { all.set(c, at); at += c.byteLength; }
  mse.queue = [];
  sb.appendBuffer(all);
}

function keepLive() {
  const video = $("video"), b = video.buffered;
  if (!b.length) return;
  const end = b.end(b.length - 1);
  if (end - video.currentTime > 0.3) video.currentTime = Math.max(b.start(b.length - 1), end - 0.08);
  if (b.length && mse.buffer && !mse.buffer.updating && video.currentTime - b.start(0) > 30) {
    mse.buffer.remove(b.start(0), video.currentTime - 10);  // keep the buffer small
  }
  if (video.paused) video.play().catch(() => {});
}

// The pixels shown now (for tests): a checksum and the alpha at the corner and the centre.
app.sample = () => {
  const video = $("video"), canvas = $("avatar"), packed = $("packed");
  let source = canvas;
  if (!packed.hidden) {
    if (video.readyState < 2) return null;
    source = document.createElement("canvas");
    source.width = packed.width;
    source.height = packed.height;
    source.getContext("2d").drawImage(packed, 0, 0);
  } else if (!video.hidden) {
    source = document.createElement("canvas");
    source.width = video.videoWidth;
    source.height = video.videoHeight;
    if (!source.width) return null;
    source.getContext("2d").drawImage(video, 0, 0);
  }
  const d = source.getContext("2d").getImageData(0, 0, source.width, source.height).data;
  let sum = 0;
  for (let i = 0; i < d.length; i += 4) sum += d[i] + 3 * d[i + 1] + 7 * d[i + 2];
  const alpha = (x, y) => d[4 * (y * source.width + x) + 3];
  return { sum, corner: alpha(0, 0), centre: alpha(source.width >> 1, source.height >> 1) };
};

// The avatar to open: the picker's choice, else ?avatar=ID, else the server's default. The
// picker lists every avatar the server holds (by name, with the id where names repeat).
function pickAvatar(listing) {
  const select = $("avatar-pick"), ids = listing.avatars.map((a) => a.id);
  if (select.options.length !== ids.length || [...select.options].some((o, i) => o.value !== ids[i])) {
    const names = listing.avatars.map((a) => a.name || a.id);
    select.replaceChildren(...listing.avatars.map((a, i) => new Option(
      names.indexOf(names[i]) !== names.lastIndexOf(names[i]) ? `${names[i]} (${a.id})` : names[i],
      a.id)));
    const asked = new URLSearchParams(location.search).get("avatar");
    select.value = ids.includes(app.avatarId) ? app.avatarId
      : ids.includes(asked) ? asked : listing.default;
  }
  app.avatarId = select.value || listing.default;
  return app.avatarId;
}

async function connect() {
  show("error", "");
  app.closed = null;
  show("state", "connecting");
  const listing = await api("GET", "/v1/avatars");
  app.avatar = await api("GET", `/v1/avatars/${encodeURIComponent(pickAvatar(listing))}`);
  setUpStyles(app.avatar);
  if ($("transport").value === "webrtc") return connectWebRtc();
  const { pick, note } = chooseFormat(app.avatar.formats);
  app.format = pick;
  show("format", note);
  app.session = await api("POST", "/v1/sessions", { avatar: app.avatar.id, format: pick });
  if (pick !== "rgba") startMse(pick);
  else { $("video").hidden = true; $("packed").hidden = true; $("avatar").hidden = false; }
  const ws = new WebSocket(app.session.stream_url,
                           ["avatar.v1", `avatar.ticket.${app.session.ticket}`]);
  ws.binaryType = "arraybuffer";
  ws.onmessage = (event) => (typeof event.data === "string" ? onText(event.data)
                                                             : onBinary(event.data));
  ws.onclose = (event) => { if (app.ws === ws) onClose(event); };  // not a replaced socket's
  app.ws = ws;
}

// WebRTC (WHEP, docs/protocol.md section 7): the offer with every candidate (the server takes
// no trickle ICE), the answer, then VP8 with the matte packed beside the colour (unpacked by
// the same shader as H.264) and Opus; the data channel carries the control messages.
const rtc = { pc: null, resource: null, rtp0: null, started: null };

async function connectWebRtc() {
  app.format = "webrtc";
  show("format", "webrtc (WHEP: VP8, matte unpacked in a WebGL shader, Opus)");
  app.session = await api("POST", "/v1/sessions", { avatar: app.avatar.id });
  const pc = new RTCPeerConnection({ iceServers: [] });
  pc.addTransceiver("video", { direction: "recvonly" });
  pc.addTransceiver("audio", { direction: "recvonly" });
  const channel = pc.createDataChannel("control");
  channel.onmessage = (event) => onText(event.data);
  channel.onclose = () => { if (app.ws === channel) onClose({ code: 1006, reason: "" }); };
  pc.onconnectionstatechange = () => {
    if (pc.connectionState === "failed" && app.ws === channel) onClose({ code: 1006, reason: "" });
  };
  const video = $("video");
  pc.ontrack = (event) => {
    if (!video.srcObject) video.srcObject = new MediaStream();
    video.srcObject.addTrack(event.track);
    video.play().catch(() => {});
  };
  rtc.pc = pc;
  rtc.rtp0 = null;
  app.ws = channel;
  $("avatar").hidden = true;
  video.hidden = true;
  $("packed").hidden = false;
  startUnpacking(video);
  countRtcFrames(video);
  await pc.setLocalDescription(await pc.createOffer());
  await new Promise((done) => {  // host candidates gather at once; a STUN server may take longer
    if (pc.iceGatheringState === "complete") return done();
    pc.onicegatheringstatechange = () => pc.iceGatheringState === "complete" && done();
    setTimeout(done, 3000);
  });
  const response = await fetch(app.session.whep_url, {
    method: "POST", body: pc.localDescription.sdp,
    headers: { "Content-Type": "application/sdp", Authorization: `Bearer ${app.session.ticket}` } });
  if (!response.ok) {  // the peer goes: Connect (or a 1012 retry) makes a new session
    const e = (await response.json()).error;
    pc.close();
    rtc.pc = null;
    throw new Error(`${e.code}: ${e.message}`);
  }
  rtc.resource = new URL(response.headers.get("Location"), app.session.whep_url).href;
  await pc.setRemoteDescription({ type: "answer", sdp: await response.text() });
}

// Frames as the video element presents them: the fps, gaps and TTFF of the WebSocket paths.
function countRtcFrames(video) {
  const pc = rtc.pc;
  const onFrame = (now, meta) => {
    if (rtc.pc !== pc) return;
    if (meta.rtpTimestamp !== undefined && rtc.rtp0 === null) rtc.rtp0 = meta.rtpTimestamp;
    const pts = meta.rtpTimestamp !== undefined
      ? Math.round((meta.rtpTimestamp - rtc.rtp0) / (90000 / app.fps)) : meta.presentedFrames;
    const uid = rtc.started !== null && pts >= rtc.started.pts ? rtc.started.uid : "";
    if (uid) rtc.started = null;
    frameDrawn(pts, uid);
    video.requestVideoFrameCallback(onFrame);
  };
  video.requestVideoFrameCallback(onFrame);
}

// The WebRTC receiver's counters (for tests): frames decoded, audio packets and energy.
app.rtcStats = async () => {
  if (!rtc.pc) return null;
  const out = { framesDecoded: 0, audioPackets: 0, audioEnergy: 0 };
  (await rtc.pc.getStats()).forEach((r) => {
    if (r.type !== "inbound-rtp") return;
    if (r.kind === "video") out.framesDecoded = r.framesDecoded || 0;
    if (r.kind === "audio") {
      out.audioPackets = r.packetsReceived || 0;
      out.audioEnergy = r.totalAudioEnergy || 0;
    }
  });
  return out;
};

function disconnect() {
  const ws = app.ws;
  app.ws = null;
  ws?.close();
  if (rtc.pc) {
    if (rtc.resource) fetch(rtc.resource, { method: "DELETE" }).catch(() => {});
    rtc.pc.close();
    rtc.pc = null;
    rtc.resource = null;
    $("video").srcObject = null;
  }
}

function onText(text) {
  const m = JSON.parse(text);
  switch (m.type) {
    case "ready": {
      const canvas = $("avatar");
      canvas.width = m.width;
      canvas.height = m.height;
      app.fps = m.fps;
      app.retries = 0;
      show("state", `streaming (${m.width}x${m.height} at ${m.fps} fps)`);
      for (const id of ["say", "stop", "mic", "audio-file"]) $(id).disabled = false;
      break;
    }
    case "queued":
      app.requestIds.set(m.utterance_id, app.sayTimes.get(m.request_id));
      if (m.request_id === "live") app.liveUid = m.utterance_id;
      break;
    case "started":
      app.speaking = m.utterance_id;
      if (app.format === "webrtc") rtc.started = { uid: m.utterance_id, pts: m.pts };
      break;
    case "ended": case "interrupted": if (app.speaking === m.utterance_id) app.speaking = null; break;
    case "stats": app.serverDropped = m.frames_dropped; show("dropped", String(m.frames_dropped)); break;
    case "error": fail(`${m.code}: ${m.message}`); break;
    case "closed": show("state", `closed: ${m.reason}`); break;
    default: break;  // pong, frame (sidecar)
  }
}

function onBinary(buffer) {
  const view = new DataView(buffer);
  const magic = String.fromCharCode(...new Uint8Array(buffer, 0, 4));
  if (magic !== "AVTR" || view.getUint8(4) !== 1) return fail("not a protocol-1 message");
  const kind = view.getUint8(5), pts = view.getUint32(8, true);
  const uid = new TextDecoder().decode(new Uint8Array(buffer, 12, 12)).replace(/\0+$/, "");
  if (kind === VIDEO && view.getUint8(6) !== 1) {  // a piece of the WebM stream
    mse.queue.push(new Uint8Array(buffer, HEADER, view.getUint32(32, true)));
    feedMse();
    frameDrawn(pts, uid);
  } else if (kind === VIDEO) {
    const width = view.getUint16(24, true), height = view.getUint16(26, true);
    const pixels = new Uint8ClampedArray(buffer, HEADER, width * height * 4);
    // putImageData keeps the alpha: the page background shows through the matte
    $("avatar").getContext("2d").putImageData(new ImageData(pixels, width, height), 0, 0);
    frameDrawn(pts, uid);
  } else if (kind === AUDIO) {
    app.audioChunks.set(uid, (app.audioChunks.get(uid) || 0) + 1);
    playAudio(new Int16Array(buffer, HEADER, view.getUint32(32, true) / 2),
              view.getUint32(28, true));
  }
}

function frameDrawn(pts, uid) {
  const now = performance.now();
  app.framesDrawn += 1;
  if (app.lastPts !== null && pts > app.lastPts + 1) app.clientGaps += pts - app.lastPts - 1;
  app.lastPts = pts;
  app.frameTimes.push(now);
  while (app.frameTimes.length && now - app.frameTimes[0] > 1000) app.frameTimes.shift();
  const saidAt = uid && app.requestIds.get(uid);
  if (saidAt !== undefined && saidAt !== null) {
    app.ttffMs = now - saidAt;
    show("ttff", `${app.ttffMs.toFixed(0)} ms`);
    app.requestIds.set(uid, null);
  }
}

function playAudio(samples, rate) {
  const ctx = app.audio;
  if (!ctx || ctx.state !== "running") return;  // no user gesture yet: silent
  const buffer = ctx.createBuffer(1, samples.length, rate);
  const channel = buffer.getChannelData(0);
  for (let i = 0; i < samples.length; i++) channel[i] = samples[i] / 32768;
  const source = ctx.createBufferSource();
  source.buffer = buffer;
  source.connect(ctx.destination);
  // chunks play back to back; a small lead keeps them gapless; on a MediaSource path the picture
  // shows later than it arrives (the buffer, one frame in the muxer), so the speech waits as long
  const start = Math.max(ctx.currentTime + 0.02 + videoLag(), app.nextAudioTime);
  source.start(start);
  app.nextAudioTime = start + buffer.duration;
}

function videoLag() {
  const video = $("video"), b = video.buffered;
  if (app.format === "rgba" || !b.length) return 0;
  return Math.max(0, b.end(b.length - 1) - video.currentTime) + 1 / app.fps;
}

function onClose(event) {
  app.closed = event.code;
  for (const id of ["say", "stop", "mic", "audio-file"]) $(id).disabled = true;
  stopMic(false);
  show("state", `closed (${event.code}${event.reason ? " " + event.reason : ""})`);
  if (event.code === 1012 && app.retries < 8) {  // the server restarts: a new session, backoff
    const delay = Math.min(10000, 500 * 2 ** app.retries++);
    show("state", `server restarting; reconnecting in ${(delay / 1000).toFixed(1)} s`);
    setTimeout(() => connect().catch((e) => fail(e.message)), delay);
  }
}

function say(text) {
  if (!isOpen()) return fail("not connected");
  if (!app.audio) app.audio = new AudioContext();
  app.audio.resume();
  if (app.format === "webrtc") $("video").muted = false;  // a user gesture: the speech plays
  const requestId = `r${performance.now().toFixed(0)}`;
  app.sayTimes.set(requestId, performance.now());
  app.ws.send(JSON.stringify({ type: "say", request_id: requestId, text,
                               tts: $("tts").checked }));
}
app.say = say;

// A recording (a dropped or chosen file): uploaded as multipart, aligned by the server, spoken
// back in the avatar's stream with the mouth in sync (docs/speech.md).
async function sayAudio(file) {
  if (!app.session) return fail("not connected");
  if (!app.audio) app.audio = new AudioContext();
  app.audio.resume();
  const form = new FormData();
  form.append("audio", file, file.name || "audio");
  const t0 = performance.now();
  const response = await fetch(`${app.session.session_url}/say/audio`,
                               { method: "POST", headers: authHeaders(), body: form });
  const data = await response.json();
  if (!response.ok) return fail(`${data.error.code}: ${data.error.message}`);
  app.requestIds.set(data.utterance_id, t0);
  app.lastAlignment = data.alignment;
  return data;
}
app.sayAudio = sayAudio;

// The microphone: 16-bit PCM at the context's rate, sent as binary messages of a live-audio
// utterance (audio_start ... end); the face follows within a fraction of a second.
async function startMic() {
  if (!isOpen()) return fail("not connected");
  if (!app.audio) app.audio = new AudioContext();
  await app.audio.resume();
  const stream = await navigator.mediaDevices.getUserMedia(
    { audio: { echoCancellation: true, noiseSuppression: true, channelCount: 1 } });
  const ctx = app.audio, source = ctx.createMediaStreamSource(stream);
  const node = ctx.createScriptProcessor(1024, 1, 1);
  app.liveUid = null;
  app.sayTimes.set("live", performance.now());
  app.ws.send(JSON.stringify({ type: "audio_start", format: "pcm_s16le",
                               sample_rate_hz: ctx.sampleRate, request_id: "live" }));
  node.onaudioprocess = (event) => {
    const input = event.inputBuffer.getChannelData(0), pcm = new Int16Array(input.length);
    for (let i = 0; i < input.length; i++) {
      pcm[i] = Math.max(-32768, Math.min(32767, Math.round(input[i] * 32767)));
    }
    if (isOpen()) app.ws.send(pcm.buffer);
  };
  const mute = ctx.createGain();
  mute.gain.value = 0;  // the processor must reach the destination to run; nothing is heard
  source.connect(node).connect(mute).connect(ctx.destination);
  app.mic = { stream, source, node, mute };
  $("mic").textContent = "Stop speaking";
  $("mic").setAttribute("aria-pressed", "true");
}

function stopMic(sendEnd = true) {
  const mic = app.mic;
  if (!mic) return;
  mic.node.onaudioprocess = null;
  mic.source.disconnect();
  mic.node.disconnect();
  mic.stream.getTracks().forEach((t) => t.stop());
  app.mic = null;
  $("mic").textContent = "Speak into the mic";
  $("mic").setAttribute("aria-pressed", "false");
  if (!sendEnd) return;
  const end = () => {
    if (app.liveUid === null) return setTimeout(end, 20);  // its queued reply is on the way
    app.ws?.send(JSON.stringify({ type: "end", utterance_id: app.liveUid }));
  };
  end();
}
app.startMic = startMic;
app.stopMic = stopMic;

// The chosen style ({preset} or {point}) and its label; the slider scales it from neutral.
function setStyle(style, label) {
  app.chosenStyle = { style, label };
  sendStyle();
}

function sendStyle() {
  if (!app.chosenStyle || !isOpen()) return;
  const intensity = Number($("intensity").value);
  const style = { ...app.chosenStyle.style, intensity };
  app.ws.send(JSON.stringify({ type: "set_style", style }));
  app.lastStyle = style;
  show("style-name", `${app.chosenStyle.label} × ${intensity.toFixed(2)}`);
}

function setUpStyles(avatar) {
  // another avatar has other presets; the slider scales its default until one is picked
  const fallback = avatar.default_style;
  app.chosenStyle = fallback ? { style: { preset: fallback }, label: fallback } : null;
  show("style-name", "(default)");
  const presets = $("presets");
  presets.replaceChildren();
  for (const p of avatar.styles) {
    const b = document.createElement("button");
    b.type = "button";
    b.textContent = p.name;
    b.onclick = () => { setStyle({ preset: p.name }, p.name); if (p.point) placeMarker(p.point); };
    presets.append(b);
  }
  showNamedStyles(avatar.named_styles || []);
  $("named").hidden = !avatar.styles_from_examples;
  const map = avatar.style_map;
  const img = $("map-img");
  if (!map) { img.hidden = true; return; }
  img.src = map.url;
  img.onclick = (event) => {
    const scale = img.naturalWidth / img.clientWidth;
    const px = event.offsetX * scale, py = event.offsetY * scale;
    const [left, top, width, height] = map.box, [x0, x1, y0, y1] = map.extent;
    if (px < left || px > left + width || py < top || py > top + height) return;
    const point = [x0 + ((px - left) / width) * (x1 - x0), y1 - ((py - top) / height) * (y1 - y0)];
    setStyle({ point }, `(${point[0].toFixed(2)}, ${point[1].toFixed(2)})`);
    placeMarker(point);
  };
}

// Styles made from an example (POST /v1/avatars/{id}/styles) live on the server process; the
// refresh button lists the ones made since the page opened.
function showNamedStyles(names) {
  const box = $("named-styles");
  box.replaceChildren();
  for (const name of names) {
    const b = document.createElement("button");
    b.type = "button";
    b.textContent = name;
    b.title = "a style made from an example";
    b.onclick = () => { setStyle({ preset: name }, name); $("marker").hidden = true; };
    box.append(b);
  }
  $("named-none").hidden = names.length > 0;
}

async function refreshNamedStyles() {
  const listed = await api("GET", `/v1/avatars/${encodeURIComponent(app.avatar.id)}/styles`);
  showNamedStyles(listed.styles.map((s) => s.name));
}
app.refreshNamedStyles = refreshNamedStyles;

function placeMarker([x, y]) {
  const img = $("map-img"), marker = $("marker");
  const [left, top, width, height] = app.avatar.style_map.box;
  const [x0, x1, y0, y1] = app.avatar.style_map.extent;
  const scale = img.clientWidth / img.naturalWidth;
  marker.style.left = `${(left + ((x - x0) / (x1 - x0)) * width) * scale}px`;
  marker.style.top = `${(top + ((y1 - y) / (y1 - y0)) * height) * scale}px`;
  marker.hidden = false;
}

setInterval(() => show("fps", app.frameTimes.length ? String(app.frameTimes.length) : "-"), 500);
window.addEventListener("error", (event) => fail(event.message));
window.addEventListener("unhandledrejection", (event) => fail(event.reason?.message || event.reason));
$("say-form").addEventListener("submit", (event) => { event.preventDefault(); say($("text").value); });
$("named-refresh").addEventListener("click", () => refreshNamedStyles().catch((e) => fail(e.message)));
$("stop").addEventListener("click", () => app.ws?.send(JSON.stringify({ type: "interrupt" })));
$("mic").addEventListener("click", () => {
  if (app.mic) stopMic();
  else startMic().catch((e) => fail(e.message));
});
$("audio-file").addEventListener("change", (event) => {
  const file = event.target.files[0];
  if (file) sayAudio(file).catch((e) => fail(e.message));
  event.target.value = "";
});
$("backdrop").addEventListener("dragover", (event) => event.preventDefault());
$("backdrop").addEventListener("drop", (event) => {
  event.preventDefault();
  const file = event.dataTransfer?.files?.[0];
  if (file) sayAudio(file).catch((e) => fail(e.message));
});
$("intensity").addEventListener("input", (event) => {
  show("intensity-value", Number(event.target.value).toFixed(2));
  sendStyle();
});
$("background").addEventListener("input", (event) => {
  $("backdrop").style.background = event.target.value;
});
$("avatar-pick").addEventListener("change", () => {  // another avatar: a new session
  app.avatarId = $("avatar-pick").value;
  disconnect();
  connect().catch((e) => fail(e.message));
});
$("transport").value = new URLSearchParams(location.search).get("transport") === "webrtc"
  ? "webrtc" : "websocket";
$("transport").addEventListener("change", () => {
  disconnect();
  connect().catch((e) => fail(e.message));
});
$("connect").addEventListener("click", () => {
  disconnect();
  connect().catch((e) => fail(e.message));
});
connect().catch((e) => fail(e.message));
