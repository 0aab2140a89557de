// ViewerPacer: how much of the broadcasts one WebSocket viewer's link may hold, and in which form
// (level) the viewer is sent them (docs/design/http-server.md, "Slow viewers"). No I/O here: the
// session tells it what it wrote and when the pong of the probe that followed came back; that
// round trip covers every queue on the way (our socket buffer, the network's, the client's), so it
// measures what the viewer really has, whatever sits between.
//
//   ViewerPacer p(cfg);
//   if (p.may_send(bytes, now)) { id = p.sent(bytes, now); /* write it, then ping with id */ }
//   p.acked(id, now);                    // that ping's pong
//   p.offered(now); p.replaced(now);     // a broadcast arrived / replaced one not yet sent
//   msg->form(p.level());
#pragma once

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <utility>

namespace relnwm::server::http {

struct PacerConfig {
  double max_delay_s = 0.3;     // broadcasts a link may hold beyond its round trip (at its measured rate)
  double period_s = 2;          // the level is reconsidered this often
  double probe_wait_s = 4;      // clean time at a level before the next better one is tried (doubles on a failed try)
  double probe_wait_max_s = 60;
  int levels = 4;               // forms 0 (full) .. levels-1 (smallest)
};

class ViewerPacer {
 public:
  using Clock = std::chrono::steady_clock;
  using Time = Clock::time_point;

  explicit ViewerPacer(PacerConfig cfg = {}) : cfg_(cfg) {}

  /// Whether a broadcast of `bytes` may be written now: always when nothing is in flight, else
  /// while what is in flight, with it, stays within the measured rate x (max_delay + round trip).
  bool may_send(std::size_t bytes, Time now);
  /// It is being written; returns the id its probe (the ping after it) carries.
  std::uint64_t sent(std::size_t bytes, Time now);
  /// The pong of probe `id` came back: everything up to it has reached the viewer.
  void acked(std::uint64_t id, Time now);
  /// A broadcast arrived for this viewer / replaced one that had not been sent yet.
  void offered(Time now);
  void replaced(Time now);

  /// The form the viewer is sent now: 0 full, higher smaller.
  int level() const { return level_; }
  std::size_t inflight_bytes() const { return inflight_bytes_; }
  /// What may be in flight now: rate x (max_delay + round trip) (bytes; 0 before any estimate).
  double cap(Time now) { return rate(now) * (cfg_.max_delay_s + min_rtt(now)); }
  /// The delivery rate measured from the acks (bytes/s: over the last second's), 0 before any.
  double rate(Time now);
  /// The shortest probe round trip of the last 10 s (s), 0 before any.
  double min_rtt(Time now);

 private:
  void reconsider(Time now);

  struct InFlight {
    std::uint64_t id;
    std::size_t bytes;
    Time sent;
  };
  PacerConfig cfg_;
  std::deque<InFlight> inflight_;
  std::size_t inflight_bytes_ = 0;
  std::uint64_t next_id_ = 1;
  Time last_ack_{};
  struct Delivery {
    Time at;
    double bytes, busy_s;  // acknowledged at `at`, delivered over busy_s
  };
  std::deque<Delivery> rates_;
  std::deque<std::pair<Time, double>> rtts_;  // the round trips (windowed min)
  // the level: this period's broadcasts and replacements, when the level last changed and how
  int level_ = 0;
  Time period_start_{};
  int offered_ = 0, replaced_ = 0, periods_ = 0;
  Time clean_since_{};
  Time raised_at_{};  // when the level was last made better (a try)
  bool trying_ = false;
  double probe_wait_s_ = 0;
};

}  // namespace relnwm::server::http
