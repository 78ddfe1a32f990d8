// The dashboard's one script (no framework): menus that apply at once, a confirmation before a
// delete, and a running fit's page followed live over its event stream.
"use strict";

(function () {
  document.querySelectorAll("select[data-autosubmit]").forEach(function (select) {
    select.addEventListener("change", function () {
      select.form.submit();
    });
  });

  document.querySelectorAll("form[data-confirm]").forEach(function (form) {
    form.addEventListener("submit", function (event) {
      if (!window.confirm(form.dataset.confirm)) {
        event.preventDefault();
      }
    });
  });

  var live = document.getElementById("live");
  if (live && live.dataset.active) {
    follow(live, live.dataset.fitId);
  }

  // Progress events update the state, the bar and the count; the loss plot is fetched again
  // (a new query string: no cached copy) at most every PLOT_SECONDS; the page reloads once,
  // when the stream ends (the fit finished, was deleted, or the session was signed out).
  function follow(live, fitId) {
    var PLOT_SECONDS = 3;
    var path = "/fits/" + encodeURIComponent(fitId);
    var state = document.getElementById("state");
    var bar = document.getElementById("progress");
    var iteration = document.getElementById("iteration");
    var total = document.getElementById("total");
    var phase = document.getElementById("phase");
    var plot = document.getElementById("plot");
    var lastPlot = Date.now();
    var pending = null;
    var ended = false;
    var source = new EventSource(path + "/events");

    function refreshPlot() {
      pending = null;
      lastPlot = Date.now();
      plot.src = path + "/plot.png?t=" + lastPlot;
    }

    function schedulePlot() {
      if (pending === null && plot) {
        pending = window.setTimeout(refreshPlot, Math.max(0, lastPlot + PLOT_SECONDS * 1000 - Date.now()));
      }
    }

    function finish() {
      if (ended) {
        return;
      }
      ended = true;
      source.close();
      if (pending !== null) {
        window.clearTimeout(pending);
      }
      window.location.reload();
    }

    source.addEventListener("progress", function (event) {
      var data = JSON.parse(event.data);
      state.textContent = data.state;
      state.className = "state state-" + data.state;
      bar.max = data.total || 1;
      bar.value = data.iteration;
      iteration.textContent = data.iteration;
      total.textContent = data.total;
      phase.textContent = data.phase || "";
      live.dataset.events = String(Number(live.dataset.events || 0) + 1);
      if (data.losses && data.losses.length) {
        schedulePlot();
      }
    });
    source.addEventListener("end", finish);
    source.addEventListener("revoked", finish);
  }
})();
