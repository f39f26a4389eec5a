// The labeling page: shows the pending segments, lets a person correct actions, sends the answers.
// Plain JS, no build step. Everything the server sends is put into the page as text, never as HTML.
// The URL brings a single-use code (?code=...), taken out of the address bar at once and exchanged for the run's
// token (POST /api/session): history, the saved session and logs keep a dead code. The token is kept in this tab's
// sessionStorage, which belongs to this origin (port included), and sent as a header: never in a cookie, which every
// port of the host would receive.
"use strict";

(() => {
  const POLL_MS = 1500;
  const WAITING = "Every segment of this batch is answered: waiting for the agent's next batch…";
  const TOKEN_KEY = "sb3-icopro-label-token";
  const TOKEN_HEADER = "X-Label-Token";
  const $ = (id) => document.getElementById(id);

  const ui = {
    server: null,       // the last /api/state
    batchId: null,
    current: 0,         // index into batch.queries
    frame: 0,
    timer: null,        // animation interval
    drafts: new Map(),  // segment_index -> {mode: null | "yes" | "no", choices: Map(step -> action)}; an action is
                        // an index, or an array of numbers for a Box action space (one slider per dimension)
    historyCount: -1,
    sending: false,
    answeredAt: 0,      // when the last answer was stored (performance.now())
    connected: null,    // null before the first reply, then whether the last call reached the server
    lostSince: null,    // when the connection was lost (Date)
    refused: null,      // the server's word when it refuses the token (401, 403)
    frames: new Map(),  // frame path -> Promise of an object URL (frames are fetched with the token header)
  };

  const CODE_HEADER = "X-Label-Code";
  const code = new URLSearchParams(location.search).get("code");
  if (location.search) history.replaceState(null, "", location.pathname);  // out of the address bar and the history
  let token = sessionStorage.getItem(TOKEN_KEY) || "";

  // The code, exchanged for the token (and so made dead) whenever the URL brings one; a tab that has a token already
  // (a reload) keeps it when the code is refused.
  async function exchange() {
    if (!code) return;
    try {
      const response = await fetch("/api/session", {
        method: "POST", headers: { [CODE_HEADER]: code }, credentials: "omit", cache: "no-store",
      });
      if (!response.ok) {
        if (!token) refuse(await errorText(response));
        return;
      }
      token = (await response.json()).token;
      sessionStorage.setItem(TOKEN_KEY, token);
    } catch (error) {
      setConnection(false, error);
    }
  }

  // A tab the server will not serve shows the refusal, and nothing of a run.
  function refuse(why) {
    document.body.classList.add("refused");
    setConnection(false, { status: 403, message: why });
  }

  // ------------------------------------------------------------------------------------------ server calls
  function api(path, options = {}) {
    const headers = { ...(options.headers || {}), [TOKEN_HEADER]: token };
    return fetch(path, { ...options, headers, credentials: "omit", cache: "no-store" });
  }

  async function getJSON(path) {
    const response = await api(path);
    if (!response.ok) {
      const error = new Error(await errorText(response));
      error.status = response.status;
      throw error;
    }
    return response.json();
  }

  async function errorText(response) {
    try {
      const body = await response.json();
      return `${response.status}: ${typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail)}`;
    } catch (_) {
      return `${response.status} ${response.statusText}`;
    }
  }

  async function refresh() {
    const asked = performance.now();
    let server;
    try {
      server = await getJSON("/api/state");
    } catch (error) {
      setConnection(false, error);
      return;
    }
    if (asked < ui.answeredAt) return;  // asked before our last answer was stored: out of date
    setConnection(true);
    onState(server);  // an error here is the page's own: reported as one, not as a lost connection
  }

  async function poll() {
    try {
      await refresh();
    } finally {
      setTimeout(poll, POLL_MS);
    }
  }

  function setConnection(ok, error) {
    const changed = ok !== ui.connected;
    ui.connected = ok;
    ui.refused = !ok && error && (error.status === 401 || error.status === 403) ? error.message : null;
    document.body.classList.toggle("refused", Boolean(ui.refused));
    // An old "Stored: ..." line must not stay under a banner that says nothing can be stored.
    if (!ok && $("message").className === "ok") showMessage("");
    if (ok) ui.lostSince = null;
    else if (!ui.lostSince) ui.lostSince = new Date();
    const el = $("connection");
    el.textContent = ok ? "connected" : ui.refused ? "refused" : "not connected";
    el.classList.toggle("lost", !ok);
    if (changed) {
      renderBanner();
      if (query()) renderAnswer();
    }
  }

  // Frames need the token header, so they are fetched, not linked: an <img src> would send no header.
  function frameSrc(path) {
    if (!ui.frames.has(path)) {
      const url = api(path).then((response) => {
        if (!response.ok) throw new Error(`${response.status}`);
        return response.blob();
      }).then((blob) => URL.createObjectURL(blob));
      url.catch(() => ui.frames.delete(path));  // asked again next time
      ui.frames.set(path, url);
    }
    return ui.frames.get(path);
  }

  function showImage(img, path) {
    img.dataset.path = path;
    frameSrc(path).then((url) => { if (img.dataset.path === path) img.src = url; }, () => {});
  }

  function forgetFrames() {
    for (const url of ui.frames.values()) url.then((u) => URL.revokeObjectURL(u), () => {});
    ui.frames.clear();
  }

  // ------------------------------------------------------------------------------------------------- state
  const batch = () => (ui.server ? ui.server.batch : null);
  const query = () => (batch() ? batch().queries[ui.current] : null);

  function draftOf(q) {
    if (!ui.drafts.has(q.segment_index)) ui.drafts.set(q.segment_index, { mode: null, choices: new Map() });
    return ui.drafts.get(q.segment_index);
  }

  function onState(server) {
    const previous = batch();
    ui.server = server;
    renderStats();
    const b = batch();
    if (!b) {
      if (previous) $("idle-text").dataset.finished = String(previous.iteration);
      if ($("message").textContent.endsWith(WAITING)) showMessage("");  // the idle text says it now
      ui.batchId = null;
      stopPlaying();
      $("segment").hidden = true;
      $("idle").hidden = false;
      $("segment-list").replaceChildren();
    } else if (b.batch_id !== ui.batchId) {
      ui.batchId = b.batch_id;
      forgetFrames();
      delete $("idle-text").dataset.finished;
      ui.drafts.clear();
      ui.current = Math.max(0, b.queries.findIndex((q) => !q.answer));
      ui.frame = 0;
      $("idle").hidden = true;
      $("segment").hidden = false;
      showMessage("");
      renderSegmentList();
      renderSegment();
    } else {
      renderSegmentList();
      renderAnswer();
    }
    renderIdle();
    renderBanner();
    if (b && b.n_left === 0 && !server.run_finished && !$("message").textContent) showMessage(WAITING, "ok");
    if (server.answers_given !== ui.historyCount) {
      ui.historyCount = server.answers_given;
      loadHistory();
    }
  }

  function renderStats() {
    const s = ui.server;
    const b = s.batch;
    $("stat-iteration").textContent = b ? b.iteration : "–";
    $("stat-left").textContent = b ? `${b.n_left} of ${b.n_queries}` : "none pending";
    $("stat-labels").textContent = `${s.labels_given} (${s.answers_given} answer${s.answers_given === 1 ? "" : "s"})`;
    $("stat-budget").textContent = s.budget_left === null ? "no limit" : `${s.budget_left} of ${s.max_labels}`;
    $("stat-time").textContent = timeLeft(s, b);
  }

  function timeLeft(s, b) {
    if (!b) return "–";
    if (b.n_left === 0) return "all answered";
    if (s.mode === "standalone" && !b.asker_running) return "run not running";
    if (!b.open) return s.read_only ? "read-only" : "timed out";
    return b.seconds_left === null ? "no limit" : formatSeconds(b.seconds_left);
  }

  // One banner says what the page can do now, when it cannot do everything: the worst news first.
  function renderBanner() {
    const s = ui.server;
    const b = batch();
    let text = "";
    let kind = "warning";
    if (ui.connected === false && s && s.run_finished) {
      [text, kind] = ["Run finished, and its labeling server has stopped: there is nothing more to label.", "finished"];
    } else if (ui.connected === false && ui.refused) {
      text = `The server refuses this page (${ui.refused}). Open the newest URL the run printed (…/?code=...).`;
      kind = "error";
    } else if (ui.connected === false) {
      text = `The labeling server is not reachable (since ${ui.lostSince.toLocaleTimeString()}): nothing can be ` +
        "stored until it is back. Answers already stored are safe; the page keeps trying.";
      kind = "error";
    } else if (!s) {
      return;
    } else if (s.run_finished) {
      text = "Run finished: training is over, no more segments will come. The answers given are in the label store.";
      kind = "finished";
    } else if (b && s.mode === "standalone" && !b.asker_running) {
      text = `The run that asked for these segments (pid ${b.asker_pid}) is not running. Answers given here are ` +
        "still stored in the label store, and a run resumed with RecordedLabeler replays them.";
    } else if (s.read_only) {
      text = "Read-only: this server shows the run and takes no answers.";
    } else if (b && !b.open && b.n_left > 0) {
      text = "This batch no longer takes answers: the wait timed out, and its unanswered segments were skipped.";
    }
    const el = $("banner");
    el.textContent = text;
    el.className = kind;
    el.hidden = !text;
  }

  function formatSeconds(seconds) {
    const s = Math.round(seconds);
    const m = Math.floor(s / 60);
    return m > 0 ? `${m} min ${String(s % 60).padStart(2, "0")} s` : `${s} s`;
  }

  function renderIdle() {
    const s = ui.server;
    const parts = [`Run ${s.run_id}`, `answers are recorded as "${s.labeler_name}"`];
    if (s.mode === "standalone") parts.push("standalone server");
    if (s.read_only) parts.push("read-only");
    const b = s.batch;
    if (b && s.mode === "standalone" && !b.asker_running) parts.push(`the run that asked (pid ${b.asker_pid}) is not running`);
    $("run-text").textContent = parts.join(" · ");
    const finished = $("idle-text").dataset.finished;
    let idle;
    if (s.run_finished) idle = "Run finished: training is over. The answers stored for this run are listed below.";
    else if (s.mode === "standalone") idle = "No batch is waiting in this run directory. Stored answers are listed below.";
    else idle = (finished ? `Iteration ${finished} is done: training goes on. ` : "") + "Waiting for the agent's next batch of segments…";
    $("idle-text").textContent = idle;
  }

  // --------------------------------------------------------------------------------------------- rendering
  // A Box action space: {kind: "box", low: [...], high: [...]}; the actions are arrays of numbers.
  const box = () => {
    const space = batch() && batch().action_space;
    return space && space.kind === "box" ? space : null;
  };

  function actionName(action) {
    const names = batch().action_names;
    if (Array.isArray(action)) return action.map((value, k) => `${names[k] ?? `action ${k}`} ${formatValue(value)}`).join(", ");
    return action >= 0 && action < names.length ? names[action] : `action ${action}`;
  }

  function formatValue(value) {
    return Number(value.toPrecision(3)).toString();
  }

  function sameAction(a, b) {
    if (Array.isArray(a) || Array.isArray(b)) {
      return Array.isArray(a) && Array.isArray(b) && a.length === b.length && a.every((value, k) => value === b[k]);
    }
    return a === b;
  }

  function statusOf(q) {
    if (q.answer) {
      if (q.answer.answer === "corrected") return ["corrected", `corrected (${Object.keys(q.answer.actions).length})`];
      return [q.answer.answer, q.answer.answer === "all_good" ? "all good" : "skipped"];
    }
    const d = ui.drafts.get(q.segment_index);
    return ["pending", d && d.mode ? "draft" : "to answer"];
  }

  function renderSegmentList() {
    const list = $("segment-list");
    const items = batch().queries.map((q, index) => {
      const li = document.createElement("li");
      const button = document.createElement("button");
      button.type = "button";
      button.classList.toggle("current", index === ui.current);
      const name = document.createElement("span");
      name.textContent = `segment ${q.segment_index}`;
      const status = document.createElement("span");
      const [kind, text] = statusOf(q);
      status.className = `status ${kind}`;
      status.textContent = text;
      button.append(name, status);
      button.addEventListener("click", () => { button.blur(); selectSegment(index); });
      li.append(button);
      return li;
    });
    list.replaceChildren(...items);
  }

  function frameUrl(q, step) {
    return `/api/frames/${encodeURIComponent(batch().batch_id)}/${q.segment_index}/${step}.png`;
  }

  function renderSegment() {
    const q = query();
    const b = batch();
    stopPlaying();
    $("segment-title").textContent =
      `Segment ${q.segment_index} · iteration ${q.iteration} · ${q.length} steps` + (q.env_index ? ` · env ${q.env_index}` : "");
    const why = whyText(q.selection);
    $("segment-why").textContent = why ? `Why this segment: ${why}` : "";
    $("segment-why").hidden = !why;
    $("frame").hidden = !q.has_frames;
    $("no-frames").hidden = q.has_frames;
    const cards = [];
    for (let step = 0; step < q.length; step++) {
      const li = document.createElement("li");
      li.className = "card";
      li.dataset.step = String(step);
      if (q.has_frames) {
        const img = document.createElement("img");
        showImage(img, frameUrl(q, step));
        img.alt = `step ${step}`;
        img.addEventListener("load", () => li.classList.toggle("pixel", img.naturalWidth < 320));
        li.append(img);
      }
      const stepText = document.createElement("span");
      stepText.className = "step";
      stepText.textContent = `step ${step}` + (q.rewards[step] ? ` · reward ${q.rewards[step]}` : "");
      const agent = document.createElement("span");
      agent.className = "agent";
      agent.textContent = `agent: ${actionName(q.actions[step])}`;
      agent.title = agent.textContent;
      li.addEventListener("click", (event) => { if (!event.target.closest("select, input, button")) showFrame(step); });
      if (box()) {
        li.append(stepText, agent, sliders(q, step));
        cards.push(li);
        continue;
      }
      const select = document.createElement("select");
      select.setAttribute("aria-label", `Correction for step ${step}`);
      // The agent's own action is [keep]: choosing it changes nothing, so it is not offered as a correction.
      const keep = document.createElement("option");
      keep.value = "keep";
      keep.textContent = "[keep]";  // the agent's action, named in full on the line above
      select.append(keep);
      for (let action = 0; action < b.n_actions; action++) {
        if (action === q.actions[step]) continue;
        const option = document.createElement("option");
        option.value = String(action);
        option.textContent = `${action < 10 ? action + ": " : ""}${actionName(action)}`;
        select.append(option);
      }
      select.addEventListener("change", () => {
        setChoice(step, select.value === "keep" ? null : Number(select.value));
        select.blur();
      });
      const fix = document.createElement("span");
      fix.className = "fix";  // the correction's name in full, wrapped: a narrow drop-down would cut it
      li.append(stepText, agent, select, fix);
      cards.push(li);
    }
    $("filmstrip").replaceChildren(...cards);
    showFrame(Math.min(ui.frame, q.length - 1));
    renderAnswer();
  }

  // A Box action space: one slider per dimension, within the space's bounds, starting at the agent's action, and a
  // [keep] button that puts the agent's action back. Dimensions not moved keep the agent's value exactly.
  function sliders(q, step) {
    const space = box();
    const group = document.createElement("div");
    group.className = "sliders";
    space.low.forEach((low, k) => {
      const high = space.high[k];
      const label = document.createElement("label");
      const name = document.createElement("span");
      name.textContent = batch().action_names[k] ?? `action ${k}`;
      const input = document.createElement("input");
      input.type = "range";
      input.min = String(low);
      input.max = String(high);
      input.step = String((high - low) / 200);
      input.dataset.dim = String(k);
      input.setAttribute("aria-label", `Step ${step}: ${name.textContent}`);
      const value = document.createElement("output");
      input.addEventListener("input", () => {
        const base = chosenAt(step) ?? q.actions[step];
        const action = base.slice();
        action[k] = Number(input.value);
        setChoice(step, action);
      });
      input.addEventListener("change", () => input.blur());
      label.append(name, input, value);
      group.append(label);
    });
    const keep = document.createElement("button");
    keep.type = "button";
    keep.className = "keep";
    keep.textContent = "[keep]";
    keep.title = "Keep the agent's action at this step (no correction)";
    keep.addEventListener("click", () => { keep.blur(); setChoice(step, null); });
    group.append(keep);
    return group;
  }

  // Why the agent asked about a segment: the query selector that chose it and its score, or a uniform draw.
  function whyText(selection) {
    if (!selection || !selection.name) return "";
    if (selection.name === "uniform") return "drawn at random (uniform)";
    const score = selection.score === null || selection.score === undefined ? "" : ` · score ${formatScore(selection.score)}`;
    return `chosen by ${selection.name}${score}`;
  }

  function formatScore(value) {
    return Math.abs(value) >= 1000 || (value !== 0 && Math.abs(value) < 0.001) ? value.toExponential(2) : value.toFixed(3);
  }

  function renderCards() {
    const q = query();
    const d = draftOf(q);
    const given = q.answer && q.answer.answer === "corrected" ? q.answer.actions : null;
    for (const li of $("filmstrip").children) {
      const step = Number(li.dataset.step);
      const chosen = given ? (given[String(step)] ?? null) : (d.choices.has(step) ? d.choices.get(step) : null);
      if (box()) {
        const shown = chosen === null ? q.actions[step] : chosen;
        for (const input of li.querySelectorAll("input")) {
          const k = Number(input.dataset.dim);
          if (document.activeElement !== input) input.value = String(shown[k]);
          input.disabled = !canAnswer(q);
          input.nextElementSibling.textContent = formatValue(shown[k]);
        }
        li.querySelector("button.keep").disabled = !canAnswer(q) || chosen === null;
      } else {
        const select = li.querySelector("select");
        select.value = chosen === null ? "keep" : String(chosen);
        select.disabled = !canAnswer(q);
        li.querySelector(".fix").textContent = chosen === null ? "" : `→ ${actionName(chosen)}`;
      }
      li.classList.toggle("corrected", chosen !== null && (given !== null || d.mode !== "no"));
      li.classList.toggle("current", step === ui.frame);
    }
    const section = $("segment");
    section.classList.toggle("mode-no", !q.answer && d.mode === "no");
    section.classList.toggle("answered", Boolean(q.answer));
  }

  function showFrame(step) {
    const q = query();
    ui.frame = Math.max(0, Math.min(step, q.length - 1));
    if (q.has_frames) {
      const img = $("frame");
      showImage(img, frameUrl(q, ui.frame));
      img.onload = () => img.classList.toggle("pixel", img.naturalWidth < 320);
    }
    const overlay = $("overlay");
    const agent = document.createElement("span");
    agent.textContent = `step ${ui.frame} · agent: ${actionName(q.actions[ui.frame])}`;
    overlay.replaceChildren(agent);
    const chosen = chosenAt(ui.frame);
    if (chosen !== null) {
      const fix = document.createElement("span");
      fix.className = "fix";
      fix.textContent = ` → ${actionName(chosen)}`;
      overlay.append(fix);
    }
    $("frame-counter").textContent = `frame ${ui.frame + 1} / ${q.length}`;
    const card = $("filmstrip").children[ui.frame];
    if (card) card.scrollIntoView({ block: "nearest", inline: "nearest" });
    renderCards();
  }

  function chosenAt(step) {
    const q = query();
    if (q.answer) return q.answer.answer === "corrected" ? (q.answer.actions[String(step)] ?? null) : null;
    const d = draftOf(q);
    return d.mode !== "no" && d.choices.has(step) ? d.choices.get(step) : null;
  }

  function renderAnswer() {
    const q = query();
    if (!q) return;
    const b = batch();
    const d = draftOf(q);
    $("btn-yes").classList.toggle("selected", q.answer ? q.answer.answer === "corrected" : d.mode === "yes");
    $("btn-no").classList.toggle("selected", q.answer ? q.answer.answer === "all_good" : d.mode === "no");
    const open = canAnswer(q);
    for (const id of ["btn-yes", "btn-no", "btn-skip"]) $(id).disabled = !open;
    $("btn-submit").disabled = !open || ui.sending || !(d.mode === "no" || (d.mode === "yes" && d.choices.size > 0));
    let summary;
    if (q.answer) {
      summary = `Answered and stored: ${describe(q.answer.answer, Object.keys(q.answer.actions).length, q.length)}.`;
    } else if (!ui.connected) {
      summary = "Not connected to the labeling server: nothing can be stored now.";
    } else if (!b.open) {
      summary = b.n_left > 0 && !ui.server.read_only
        ? "This batch no longer takes answers (the wait timed out)."
        : "This server takes no answers.";
    } else if (d.mode === "no") {
      summary = `All ${q.length} steps will be labeled with the agent's own actions.`;
    } else if (d.mode === "yes" && d.choices.size > 0) {
      const parts = [...d.choices.entries()].sort((x, y) => x[0] - y[0]).map(([s, a]) => `step ${s} → ${actionName(a)}`);
      summary = `${d.choices.size} correction${d.choices.size > 1 ? "s" : ""}: ${parts.join(", ")}.`;
    } else if (d.mode === "yes") {
      summary = box()
        ? "Move the sliders of the frames to correct to the better action; [keep] puts the agent's back."
        : "Pick the better action on the frames to correct (keys 0–9 or ↑ ↓); [keep] leaves the agent's.";
    } else {
      summary = "Watch the segment, then answer Yes (and pick corrections) or No.";
    }
    $("answer-summary").textContent = summary;
    renderCards();
  }

  // Whether an answer to q could be stored now: not answered yet, the batch open, the server reachable.
  function canAnswer(q) {
    return Boolean(ui.connected) && !q.answer && batch().open;
  }

  function describe(kind, nCorrections, length) {
    if (kind === "all_good") return `all good (${length} labels)`;
    if (kind === "skipped") return "skipped (no label)";
    return `${nCorrections} correction${nCorrections > 1 ? "s" : ""}`;
  }

  function showMessage(text, kind) {
    const el = $("message");
    el.textContent = text;
    el.className = kind || "";
  }

  // ------------------------------------------------------------------------------------------------ actions
  function selectSegment(index) {
    const b = batch();
    if (!b || index < 0 || index >= b.queries.length) return;
    ui.current = index;
    ui.frame = 0;
    renderSegmentList();
    renderSegment();
  }

  function setMode(mode) {
    const q = query();
    if (!q || !canAnswer(q)) return;
    draftOf(q).mode = mode;
    renderSegmentList();
    renderAnswer();
    showFrame(ui.frame);
  }

  function setChoice(step, action) {
    const q = query();
    if (!q) return;
    if (!canAnswer(q)) {
      showMessage(q.answer ? "This segment is already answered: its answer is stored and final."
        : "Nothing can be stored now (see the banner).", "error");
      renderCards();
      return;
    }
    if (action !== null && !Array.isArray(action) && (action < 0 || action >= batch().n_actions)) return;
    if (action !== null && sameAction(action, q.actions[step])) {
      action = null;  // the agent's own action: no change, so no correction
      showMessage(`Step ${step}: ${actionName(q.actions[step])} is what the agent did, so the step keeps it (no correction).`);
    }
    const d = draftOf(q);
    if (action === null) d.choices.delete(step);
    else {
      d.choices.set(step, action);
      d.mode = "yes";
    }
    renderSegmentList();
    renderAnswer();
    showFrame(step);
  }

  function cycleChoice(direction) {
    const q = query();
    if (!q || box()) return;  // sliders take the arrow keys themselves
    const others = Array.from({ length: batch().n_actions }, (_, k) => k).filter((k) => k !== q.actions[ui.frame]);
    const options = [null, ...others];
    const d = draftOf(q);
    const now = d.choices.has(ui.frame) ? d.choices.get(ui.frame) : null;
    const next = options[(options.indexOf(now) + direction + options.length) % options.length];
    setChoice(ui.frame, next);
  }

  function togglePlay() {
    if (ui.timer) {
      stopPlaying();
      return;
    }
    const q = query();
    if (!q) return;
    if (ui.frame >= q.length - 1) showFrame(0);
    const fps = Number($("speed").value) || 4;
    ui.timer = setInterval(() => {
      if (ui.frame >= query().length - 1) stopPlaying();
      else showFrame(ui.frame + 1);
    }, 1000 / fps);
    $("btn-play").textContent = "⏸ pause";
  }

  function stopPlaying() {
    if (ui.timer) clearInterval(ui.timer);
    ui.timer = null;
    $("btn-play").textContent = "▶ play";
  }

  async function submit(kind) {
    const q = query();
    const b = batch();
    if (!q || !canAnswer(q) || ui.sending) return;
    const d = draftOf(q);
    kind = kind || (d.mode === "no" ? "all_good" : d.mode === "yes" ? "corrected" : null);
    if (kind === null) {
      showMessage("Answer Yes (and pick corrections) or No first.", "error");
      return;
    }
    if (kind === "corrected" && d.choices.size === 0) {
      showMessage("Pick at least one corrective action, or answer No, all good.", "error");
      return;
    }
    const actions = {};
    if (kind === "corrected") for (const [step, action] of d.choices) actions[String(step)] = action;
    const body = { batch_id: b.batch_id, iteration: q.iteration, segment_index: q.segment_index, answer: kind, actions };
    ui.sending = true;
    renderAnswer();
    showMessage("Sending…");
    let result = null;
    try {
      const response = await api("/api/answers", {
        method: "POST",
        headers: { "Content-Type": "application/json" },
        body: JSON.stringify(body),
      });
      if (response.ok) result = await response.json();
      else showMessage(`Not stored — ${await errorText(response)}`, "error");
    } catch (error) {  // the request did not reach the server, or its reply was cut
      setConnection(false, error);
      showMessage(`Not stored — ${error.message}. Try again.`, "error");
    }
    ui.sending = false;
    if (result === null) {
      if (query()) renderAnswer();
      return;
    }
    ui.answeredAt = performance.now();
    setConnection(true);
    q.answer = { answer: kind, actions };
    onState(result.state);  // the header, the list and the history as they are with this answer
    const now = batch();
    if (now && now.batch_id === b.batch_id) {
      const next = now.queries.findIndex((other) => !other.answer);
      if (next >= 0 && next !== ui.current) selectSegment(next);
      else renderAnswer();
    }
    const done = now && now.batch_id === b.batch_id && now.n_left === 0 ? ` ${WAITING}` : "";
    showMessage((result.status === "already_stored"
      ? `Segment ${q.segment_index} was already stored with this answer.`
      : `Stored: segment ${q.segment_index}, ${describe(kind, Object.keys(actions).length, q.length)}.`) + done, "ok");
  }

  async function loadHistory() {
    try {
      const data = await getJSON("/api/answers?limit=25");
      const rows = data.answers.map((a) => {
        const tr = document.createElement("tr");
        const cells = [a.iteration, a.segment_index, a.answer.replace("_", " "), a.n_labels, a.labeler_name,
          whyText(a.selection) || "–", new Date(a.created_at * 1000).toLocaleTimeString()];
        for (const value of cells) {
          const td = document.createElement("td");
          td.textContent = String(value);
          tr.append(td);
        }
        return tr;
      });
      $("history-rows").replaceChildren(...rows);
    } catch (_) {
      // the next state poll reports the connection
    }
  }

  // --------------------------------------------------------------------------------------------- controls
  const clicks = {
    "btn-first": () => showFrame(0),
    "btn-prev": () => showFrame(ui.frame - 1),
    "btn-play": togglePlay,
    "btn-next": () => showFrame(ui.frame + 1),
    "btn-last": () => showFrame(query().length - 1),
    "btn-yes": () => setMode("yes"),
    "btn-no": () => setMode("no"),
    "btn-submit": () => submit(),
    "btn-skip": () => submit("skipped"),
    "help-toggle": toggleHelp,
    "help-close": toggleHelp,
  };
  for (const [id, handler] of Object.entries(clicks)) {
    $(id).addEventListener("click", (event) => {
      event.currentTarget.blur();  // so Space and Enter stay the page's shortcuts
      if (id.startsWith("help-") || query()) handler();
    });
  }
  $("speed").addEventListener("change", () => {
    $("speed").blur();
    if (ui.timer) { stopPlaying(); togglePlay(); }
  });

  document.addEventListener("keydown", (event) => {
    if (event.ctrlKey || event.metaKey || event.altKey) return;
    const key = event.key;
    // A focused slider moves with the arrow, Home, End and Page keys: they are its own, not the page's shortcuts.
    if (event.target instanceof HTMLInputElement && event.target.type === "range" && /^(Arrow|Home|End|Page)/.test(key)) return;
    if (key === "?" || (key === "Escape" && !$("help").hidden)) {
      toggleHelp();
      event.preventDefault();
      return;
    }
    const q = query();
    if (!q) return;
    let handled = true;
    if (key === "ArrowLeft") showFrame(ui.frame - 1);
    else if (key === "ArrowRight") showFrame(ui.frame + 1);
    else if (key === "Home") showFrame(0);
    else if (key === "End") showFrame(q.length - 1);
    else if (key === " ") togglePlay();
    else if (key === "ArrowUp") cycleChoice(-1);
    else if (key === "ArrowDown") cycleChoice(1);
    else if (/^[0-9]$/.test(key) && !box()) setChoice(ui.frame, Number(key));
    else if (key === "k" || key === "K" || key === "Backspace" || key === "Delete") setChoice(ui.frame, null);
    else if (key === "y" || key === "Y") setMode("yes");
    else if (key === "n" || key === "N") setMode("no");
    else if (key === "Enter") submit();
    else if (key === "[" || key === "PageUp") selectSegment(ui.current - 1);
    else if (key === "]" || key === "PageDown") selectSegment(ui.current + 1);
    else handled = false;
    if (handled) event.preventDefault();
  });

  function toggleHelp() {
    $("help").hidden = !$("help").hidden;
  }

  exchange().then(() => {
    if (!token) {
      if (!document.body.classList.contains("refused")) refuse("this tab has no token: its link carried no code");
      return;  // nothing to ask the server for
    }
    poll();
  });
})();
