// Shared by the player and the dashboard (prepended to each page's script by src/view/page.rs).
"use strict";
const $ = (s) => document.getElementById(s);
/** A new element with attributes and optional text. */
const el = (tag, attrs = {}, text) => {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
};
