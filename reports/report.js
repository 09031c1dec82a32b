/* vico reports: draw the plotly figures embedded as JSON data, make tables sortable by a click on a header. */
(function () {
  "use strict";

  function readJson(id) {
    var node = document.getElementById(id);
    if (!node) {
      throw new Error("vico: no data element " + id);
    }
    return JSON.parse(node.textContent);
  }

  function drawPlots() {
    var divs = Array.prototype.slice.call(document.querySelectorAll("div.plot[data-figure]"));
    if (!divs.length) {
      document.body.setAttribute("data-plots", "none");
      return;
    }
    if (typeof Plotly === "undefined") {
      console.error("vico: plotly.js is not in the page");
      document.body.setAttribute("data-plots", "failed");
      return;
    }
    var template = readJson("vico-plot-template");
    var config = {
      responsive: true,
      displaylogo: false,
      scrollZoom: true,
      toImageButtonOptions: { format: "png", scale: 2 }
    };
    var pending = divs.map(function (div) {
      var figure = readJson(div.getAttribute("data-figure"));
      figure.layout.template = template;
      return Plotly.newPlot(div, figure.data, figure.layout, config).then(function () {
        div.setAttribute("data-drawn", "yes");
      });
    });
    Promise.all(pending).then(
      function () {
        document.body.setAttribute("data-plots", "ready");
      },
      function (err) {
        console.error("vico: a figure failed to draw: " + err);
        document.body.setAttribute("data-plots", "failed");
      }
    );
  }

  // A cell's sort key: its data-sort attribute, else its text; null (missing) sorts last.
  function sortKey(cell, numeric) {
    var raw = cell.hasAttribute("data-sort") ? cell.getAttribute("data-sort") : cell.textContent.trim();
    if (raw === "") {
      return null;
    }
    if (numeric) {
      var value = parseFloat(raw);
      return isNaN(value) ? null : value;
    }
    return raw.toLowerCase();
  }

  function sortBy(table, column, header) {
    var ascending = header.getAttribute("aria-sort") !== "ascending";
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (th) {
      th.removeAttribute("aria-sort");
    });
    header.setAttribute("aria-sort", ascending ? "ascending" : "descending");
    var numeric = header.getAttribute("data-type") === "number";
    var body = table.tBodies[0];
    var rows = Array.prototype.slice.call(body.rows).map(function (row, index) {
      return { row: row, index: index, key: sortKey(row.cells[column], numeric) };
    });
    rows.sort(function (a, b) {
      if (a.key === null || b.key === null) {
        if (a.key === b.key) {
          return a.index - b.index;
        }
        return a.key === null ? 1 : -1;
      }
      var c = numeric ? a.key - b.key : a.key.localeCompare(b.key);
      if (c === 0) {
        return a.index - b.index;
      }
      return ascending ? c : -c;
    });
    rows.forEach(function (item) {
      body.appendChild(item.row);
    });
  }

  function makeSortable(table) {
    if (!table.tHead || !table.tBodies.length) {
      return;
    }
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (th, column) {
      if (th.hasAttribute("data-nosort")) {
        return;
      }
      var button = document.createElement("button");
      button.type = "button";
      button.className = "sort";
      button.title = "sort by this column";
      while (th.firstChild) {
        button.appendChild(th.firstChild);
      }
      th.appendChild(button);
      button.addEventListener("click", function () {
        sortBy(table, column, th);
      });
    });
  }

  Array.prototype.forEach.call(document.querySelectorAll("table.sortable"), makeSortable);
  drawPlots();
})();
