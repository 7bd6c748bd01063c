// lo-bench dashboard: draws the charts a page embeds, sorts tables, keeps unfinished pages fresh.
"use strict";

const PLOT_CONFIG = {displaylogo: false, responsive: true};

// Plotly neither wraps a title nor shrinks a legend: on a phone-wide chart the title breaks over
// lines at spaces and the text gets a little smaller, so nothing is cut off at the sides.
const NARROW_PX = 600;

function wrapped(text, characters) {
  const lines = [];
  let line = "";
  for (const word of text.split(" ")) {
    if (line && line.length + 1 + word.length > characters) { lines.push(line); line = word; }
    else line = line ? line + " " + word : word;
  }
  return lines.concat(line ? [line] : []).join("<br>");
}

function fitToWidth(layout, width) {
  if (width >= NARROW_PX) return layout;
  const characters = Math.max(20, Math.floor(width / 8));
  const title = layout.title || {};
  const fitted = {...layout, font: {...(layout.font || {}), size: 11}};
  if (title.text) {
    const lines = wrapped(title.text, characters);
    const subtitle = title.subtitle && title.subtitle.text ? wrapped(title.subtitle.text, characters + 6) : null;
    const extra = (lines.split("<br>").length - 1) * 18 + (subtitle ? (subtitle.split("<br>").length - 1) * 15 : 0);
    fitted.title = {...title, text: lines, font: {...(title.font || {}), size: 13},
                    ...(subtitle ? {subtitle: {...title.subtitle, text: subtitle}} : {})};
    fitted.margin = {...(layout.margin || {}), t: ((layout.margin || {}).t || 50) + extra, l: 55, r: 10};
    fitted.height = (layout.height || 450) + extra;
  }
  return fitted;
}

function renderCharts(root) {
  if (!window.Plotly) return;
  for (const holder of root.querySelectorAll("script[data-chart]")) {
    const figure = JSON.parse(holder.textContent);
    const element = document.getElementById(holder.dataset.chart);
    Plotly.newPlot(element, figure.data, fitToWidth(figure.layout, element.clientWidth), PLOT_CONFIG);
  }
}

function cellValue(row, column, numeric) {
  const cell = row.children[column];
  const raw = cell.dataset.value !== undefined ? cell.dataset.value : cell.textContent.trim();
  if (!numeric) return raw.toLowerCase();
  return raw === "" ? null : Number(raw);
}

// Rows without a value (a configuration that never ran on a dataset) stay last in either direction.
function sortBy(table, header) {
  const column = Array.prototype.indexOf.call(header.parentNode.children, header);
  const numeric = header.dataset.sort === "number";
  const ascending = header.getAttribute("aria-sort") !== "ascending";
  for (const other of header.parentNode.children) other.removeAttribute("aria-sort");
  header.setAttribute("aria-sort", ascending ? "ascending" : "descending");
  const body = table.tBodies[0];
  const rows = Array.from(body.rows);
  rows.sort((a, b) => {
    const x = cellValue(a, column, numeric), y = cellValue(b, column, numeric);
    if (x === null || y === null) return (x === null) - (y === null);
    const order = x < y ? -1 : x > y ? 1 : 0;
    return ascending ? order : -order;
  });
  for (const row of rows) body.appendChild(row);
}

function makeSortable(root) {
  for (const table of root.querySelectorAll("table.sortable")) {
    for (const header of table.querySelectorAll("thead th[data-sort]")) {
      header.tabIndex = 0;
      header.addEventListener("click", () => sortBy(table, header));
      header.addEventListener("keydown", (event) => { if (event.key === "Enter") sortBy(table, header); });
    }
  }
}

// A region marked data-refresh-s is replaced by its newer self from the same address until the
// server renders it without the mark, i.e. until nothing in it is queued or running.
function keepFresh() {
  const region = document.querySelector("[data-refresh-s]");
  if (!region) return;
  setTimeout(async () => {
    let next = region;
    try {
      const response = await fetch(window.location.href, {credentials: "same-origin", cache: "no-store"});
      if (response.ok) {
        const fresh = new DOMParser().parseFromString(await response.text(), "text/html").getElementById(region.id);
        if (fresh) {
          if (window.Plotly) region.querySelectorAll(".js-plotly-plot").forEach((plot) => Plotly.purge(plot));
          region.replaceWith(fresh);
          renderCharts(fresh);
          makeSortable(fresh);
          next = fresh;
        }
      }
    } catch (error) {
      // the server is briefly unreachable: try again at the next tick
    }
    if (next.isConnected && next.hasAttribute("data-refresh-s")) keepFresh();
  }, Number(region.dataset.refreshS) * 1000);
}

document.addEventListener("DOMContentLoaded", () => {
  renderCharts(document);
  makeSortable(document);
  for (const select of document.querySelectorAll("select[data-autosubmit]")) {
    select.addEventListener("change", () => select.form.submit());
  }
  keepFresh();
});
