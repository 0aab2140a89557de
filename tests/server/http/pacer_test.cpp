// ViewerPacer against a simulated link (a FIFO of a given rate and delay): what a viewer would see
// of a camera, plan and state stream through it, in simulated time (no sleeps, no real sockets;
// server_test.cpp and serve_test.cpp run the real thing).
#include "server/http/pacer.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <optional>
#include <ostream>
#include <vector>

namespace relnwm::server::http {
namespace {

using Clock = ViewerPacer::Clock;
using Time = ViewerPacer::Time;

struct Stream {  // a broadcast channel: a message every period_s, of these sizes per level
  double period_s;
  std::array<std::size_t, 4> bytes;
};

struct Seen {
  int frames = 0;       // camera frames delivered in the measured window
  double max_age = 0;   // their worst age at the viewer (delivery - creation)
  int min_level = 99, max_level = -1;
  int level_at_end = 0;
  std::array<double, 4> time_at{};  // seconds at each level in the measured window
};

std::ostream& operator<<(std::ostream& o, const Seen& s) {
  return o << "frames " << s.frames << ", worst age " << s.max_age << " s, levels " << s.min_level << ".." << s.max_level
           << " (at the end " << s.level_at_end << "), seconds at each level " << s.time_at[0] << " " << s.time_at[1] << " "
           << s.time_at[2] << " " << s.time_at[3];
}

// A link of `rate(t)` bytes/s and one-way `delay_s`; the server side pacing with `p`, newest wins
// per channel, probes acknowledged when the viewer has everything before them (a delay later).
Seen simulate(ViewerPacer& p, double seconds, double measure_from, const std::function<double(double)>& rate,
              double delay_s, const std::vector<Stream>& streams, int camera = 0) {
  const Time t0 = Clock::now();
  auto at = [&](double s) { return t0 + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s)); };
  struct Slot {
    double created = -1;
    int channel = 0;
  };
  std::vector<std::optional<Slot>> slots(streams.size());
  std::vector<double> next(streams.size(), 0);
  struct Wire {
    double done;  // delivered at the viewer
    std::uint64_t probe;
    double created;
    int channel;
  };
  std::vector<Wire> wire;
  double link_free = 0;
  Seen seen;
  const double dt = 0.001;
  int rr = 0;
  for (double t = 0; t < seconds; t += dt) {
    for (std::size_t c = 0; c < streams.size(); ++c)
      if (t >= next[c]) {
        next[c] += streams[c].period_s;
        p.offered(at(t));
        if (slots[c]) p.replaced(at(t));
        slots[c] = Slot{t, static_cast<int>(c)};
      }
    // acks: the pong of a probe comes back a delay after the viewer got its message
    for (auto it = wire.begin(); it != wire.end();) {
      if (it->done + delay_s <= t) {
        if (it->channel == camera && it->created >= measure_from) {
          ++seen.frames;
          seen.max_age = std::max(seen.max_age, it->done - it->created);
        }
        p.acked(it->probe, at(t));
        it = wire.erase(it);
      } else {
        ++it;
      }
    }
    // the writer: round robin over the pending slots, as far as the pacer lets it
    for (;;) {
      int c = -1;
      for (std::size_t k = 0; k < slots.size() && c < 0; ++k)
        if (slots[(rr + k) % slots.size()]) c = static_cast<int>((rr + k) % slots.size());
      if (c < 0) break;
      const std::size_t bytes = streams[c].bytes[p.level()];
      if (!p.may_send(bytes, at(t))) break;
      rr = (c + 1) % static_cast<int>(slots.size());
      const std::uint64_t id = p.sent(bytes, at(t));
      link_free = std::max(link_free, t) + static_cast<double>(bytes) / rate(t);
      wire.push_back({link_free + delay_s, id, slots[c]->created, c});
      slots[c].reset();
    }
    if (t >= measure_from) {
      seen.min_level = std::min(seen.min_level, p.level());
      seen.max_level = std::max(seen.max_level, p.level());
      seen.time_at[p.level()] += dt;
    }
  }
  seen.level_at_end = p.level();
  return seen;
}

// The onboard server's streams: camera 10 Hz (JPEG q80 / 50 / 30 / 30 at half size), plans 2 Hz
// (with candidates, then without), state 5 Hz.
const std::vector<Stream> kStreams = {
    {0.1, {24000, 14000, 10000, 3500}},
    {0.5, {25000, 600, 600, 600}},
    {0.2, {1500, 1500, 1500, 1500}},
};

TEST(ViewerPacer, AFastLinkGetsEverythingInFullForm) {
  ViewerPacer p;
  const Seen s = simulate(p, 20, 5, [](double) { return 12.5e6; }, 0.002, kStreams);
  EXPECT_EQ(s.max_level, 0) << s;
  EXPECT_GE(s.frames, 149) << s;  // 10 Hz for 15 s
  EXPECT_LT(s.max_age, 0.05) << s;
}

TEST(ViewerPacer, ASlowLinkKeepsALiveCameraAtASmallerForm) {
  ViewerPacer p;  // 1 Mbit/s: the full streams need about 2 Mbit/s
  const Seen s = simulate(p, 30, 8, [](double) { return 125e3; }, 0.02, kStreams);
  EXPECT_LT(s.time_at[0], 0.25 * 22) << "mostly in a smaller form (the full one is tried now and then): " << s;
  EXPECT_LE(s.max_age, 1.0) << s;
  EXPECT_GE(s.frames, 3 * 22) << s;  // at least 3 frames a second over the 22 s measured
}

TEST(ViewerPacer, WithoutPacingTheSameLinkFallsSecondsBehind) {
  // the same link with nothing held back (what a socket buffer does): the test above would fail
  PacerConfig cfg;
  cfg.max_delay_s = 1e9;
  ViewerPacer p(cfg);
  const Seen s = simulate(p, 30, 8, [](double) { return 125e3; }, 0.02, kStreams);
  EXPECT_GT(s.max_age, 3.0) << s;
}

TEST(ViewerPacer, AVerySlowLinkStillGetsFreshFramesAtTheSmallestForm) {
  ViewerPacer p;  // 128 kbit/s, 100 ms round trip: a frame of the smallest form alone takes 0.2 s
  const Seen s = simulate(p, 40, 15, [](double) { return 16e3; }, 0.05, kStreams);
  EXPECT_EQ(s.level_at_end, 3) << s;
  EXPECT_GE(s.frames, 2 * 25) << s;
  EXPECT_LE(s.max_age, 1.5) << s;
}

TEST(ViewerPacer, AFarButFastLinkIsNotMistakenForASlowOne) {
  ViewerPacer p;  // 40 Mbit/s, 300 ms round trip
  const Seen s = simulate(p, 30, 5, [](double) { return 5e6; }, 0.15, kStreams);
  EXPECT_EQ(s.max_level, 0) << s;
  EXPECT_GE(s.frames, 245) << s;
  EXPECT_LT(s.max_age, 0.2) << s;
}

TEST(ViewerPacer, ALinkThatRecoversGetsTheFullFormBack) {
  ViewerPacer p;
  const Seen s = simulate(p, 90, 0, [](double t) { return t < 20 ? 125e3 : 12.5e6; }, 0.02, kStreams);
  EXPECT_GT(s.max_level, 0) << s;
  EXPECT_EQ(s.level_at_end, 0) << s;
}

TEST(ViewerPacer, AViewerThatNeverAnswersIsSentOneMessage) {
  ViewerPacer p;
  const Time t = Clock::now();
  EXPECT_TRUE(p.may_send(1000, t));
  p.sent(1000, t);
  EXPECT_FALSE(p.may_send(10, t + std::chrono::seconds(5)));
  EXPECT_EQ(p.inflight_bytes(), 1000u);
  const std::uint64_t second = (p.acked(1, t + std::chrono::seconds(6)), p.sent(500, t + std::chrono::seconds(6)));
  p.acked(1, t + std::chrono::seconds(7));  // a late duplicate of the first pong: nothing more acknowledged
  EXPECT_EQ(p.inflight_bytes(), 500u);
  p.acked(second, t + std::chrono::seconds(7));
  EXPECT_EQ(p.inflight_bytes(), 0u);
}

}  // namespace
}  // namespace relnwm::server::http
