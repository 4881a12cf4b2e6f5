// What the pages' scripts share: times and durations written as the server writes them.
const voiSweep = {
  when: text => text ? new Date(text).toISOString().replace("T", " ").slice(0, 19) + " UTC" : "—",
  seconds: value => value == null ? "—"
    : value >= 60 ? `${Math.floor(value / 60)} min ${Math.round(value % 60)} s` : `${value.toFixed(1)} s`,
};
