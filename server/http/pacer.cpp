#include "server/http/pacer.hpp"

#include <algorithm>

namespace relnwm::server::http {

namespace {

double secs(ViewerPacer::Clock::duration d) { return std::chrono::duration<double>(d).count(); }

constexpr double kRateWindowS = 1;
constexpr double kRttWindowS = 10;
constexpr double kCongested = 0.1;  // replaced share of a period's broadcasts that makes it congested
constexpr int kMinOffered = 5;      // fewer broadcasts in a period: no verdict

}  // namespace

bool ViewerPacer::may_send(std::size_t bytes, Time now) {
  if (inflight_.empty()) return true;
  return static_cast<double>(inflight_bytes_ + bytes) <= cap(now);
}

std::uint64_t ViewerPacer::sent(std::size_t bytes, Time now) {
  inflight_.push_back({next_id_, bytes, now});
  inflight_bytes_ += bytes;
  return next_id_++;
}

void ViewerPacer::acked(std::uint64_t id, Time now) {
  if (inflight_.empty() || id < inflight_.front().id) return;  // a stale or foreign pong
  std::size_t bytes = 0;
  Time first_sent = inflight_.front().sent, probe_sent = first_sent;
  while (!inflight_.empty() && inflight_.front().id <= id) {
    bytes += inflight_.front().bytes;
    probe_sent = inflight_.front().sent;
    inflight_bytes_ -= inflight_.front().bytes;
    inflight_.pop_front();
  }
  // The link delivered `bytes` since it was last known idle (the previous ack) or since the
  // first of them was written, whichever is later.
  rates_.push_back({now, static_cast<double>(bytes), std::max(0.0, secs(now - std::max(last_ack_, first_sent)))});
  rtts_.emplace_back(now, secs(now - probe_sent));
  last_ack_ = now;
  reconsider(now);
}

// Bytes over busy time of the last second's acknowledgements: one ack alone can be far off (a
// link that delivers in bursts, a small message answered at once after a long one), their sum not.
double ViewerPacer::rate(Time now) {
  while (rates_.size() > 1 && secs(now - rates_.front().at) > kRateWindowS) rates_.pop_front();
  double bytes = 0, busy = 0;
  for (const auto& r : rates_) {
    bytes += r.bytes;
    busy += r.busy_s;
  }
  return busy > 0 ? bytes / busy : 0;
}

double ViewerPacer::min_rtt(Time now) {
  while (rtts_.size() > 1 && secs(now - rtts_.front().first) > kRttWindowS) rtts_.pop_front();
  if (rtts_.empty()) return 0;
  double r = rtts_.front().second;
  for (const auto& [t, v] : rtts_) r = std::min(r, v);
  return r;
}

void ViewerPacer::offered(Time now) {
  ++offered_;
  reconsider(now);
}

void ViewerPacer::replaced(Time now) {
  ++replaced_;
  reconsider(now);
}

// Once a period: a period in which more than a tenth of the broadcasts were replaced before they
// could be sent is congested and the level goes one smaller; a level held clean for probe_wait is
// left for the next better one; the first period of a connection gives no verdict (the rate is
// being measured: one message in flight at first, more with each acknowledgement) (a try: congested within a period of it, the try failed and the
// wait doubles).
void ViewerPacer::reconsider(Time now) {
  if (period_start_ == Time{}) period_start_ = clean_since_ = now;
  if (probe_wait_s_ == 0) probe_wait_s_ = cfg_.probe_wait_s;
  if (secs(now - period_start_) < cfg_.period_s) return;
  // the first period measures the link (its rate estimate grows from one message in flight)
  const bool verdict = offered_ >= kMinOffered && periods_++ > 0;
  const bool congested = verdict && replaced_ > kCongested * offered_;
  period_start_ = now;
  offered_ = replaced_ = 0;
  if (trying_ && secs(now - raised_at_) > 2 * cfg_.period_s) trying_ = false;  // the try held
  if (congested) {
    if (trying_) probe_wait_s_ = std::min(2 * probe_wait_s_, cfg_.probe_wait_max_s);
    trying_ = false;
    level_ = std::min(level_ + 1, cfg_.levels - 1);
    clean_since_ = now;
  } else if (!verdict) {
    clean_since_ = now;  // an idle period says nothing about the link
  } else if (level_ > 0 && secs(now - clean_since_) >= probe_wait_s_) {
    --level_;
    trying_ = true;
    raised_at_ = clean_since_ = now;
  } else if (level_ == 0) {
    probe_wait_s_ = cfg_.probe_wait_s;
  }
}

}  // namespace relnwm::server::http
