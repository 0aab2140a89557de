#include "server/navigator_service.hpp"

#include "engine/core/fault_barrier.hpp"

#include <cmath>
#include <cstdio>
#include <exception>
#include <string>
#include <vector>

namespace relnwm::server {

namespace {
std::string fixed_s(double s) {
  char b[32];
  std::snprintf(b, sizeof b, "%.2f", s);
  return b;
}
}  // namespace

using Clock = std::chrono::steady_clock;
using robot::seconds_since;

NavigatorService::NavigatorService(NavigatorConfig config, const engine::VitEncoder& encoder,
                                   const engine::WorldModel& model, robot::RobotLink& robot, Clock::time_point epoch,
                                   double tick_hz, ComputeLane* lane, std::optional<Recognizer> recognizer)
    : nav_(std::move(config), encoder, model, std::make_unique<ThreadPlanExecutor>(lane), recognizer),
      robot_(robot),
      epoch_(epoch),
      tick_hz_(tick_hz) {
  if (!(tick_hz_ > 0)) throw Error("navigator service: tick_hz must be > 0");
  status_ = nav_.status();
}

NavigatorService::~NavigatorService() { stop(); }

void NavigatorService::start() {
  if (running_.exchange(true)) return;
  halted_.store(false);
  thread_ = std::thread([this] { loop(); });
}

void NavigatorService::stop() {
  {
    std::lock_guard motion(motion_mu_);
    halted_.store(true);  // the robot first: no follow() from here on, not even by the tick in progress
    robot_.halt();
  }
  if (!running_.exchange(false)) return;
  if (thread_.joinable()) thread_.join();
  robot_.halt();  // after the join: the loop cannot follow() once more
  std::lock_guard lock(mu_);  // nobody waits forever on a command that will never run
  for (auto& q : queue_) q.done.set_exception(std::make_exception_ptr(Error("the navigator has stopped")));
  queue_.clear();
}

void NavigatorService::call(const Command& command, std::chrono::milliseconds timeout) {
  std::future<void> f;
  auto claimed = std::make_shared<std::atomic<bool>>(false);
  {
    std::lock_guard lock(mu_);
    if (!running_.load()) throw Error("the navigator is not running");
    queue_.push_back({command, std::promise<void>(), claimed});
    f = queue_.back().done.get_future();
  }
  // the caller and the navigator race to claim the command: whoever flips `claimed` first decides
  // whether it runs (then the caller waits for it to finish) or is withdrawn (it never runs)
  if (f.wait_for(timeout) != std::future_status::ready && !claimed->exchange(true))
    throw NavigatorTimeout("the navigator did not take the command within " + std::to_string(timeout.count()) + " ms (withdrawn)");
  f.get();
}

void NavigatorService::estop() {
  {
    std::lock_guard motion(motion_mu_);  // no follow() between the flag and the stop
    estop_pending_.store(true);          // a plan finishing now must not move the robot again
    if (drive_.active) drive_ = {.active = false, .velocity = {}, .since = drive_.since, .ended = "e-stop"};
    robot_.estop();                      // now, even while a plan is being computed
  }
  std::lock_guard lock(mu_);
  queue_.push_back({[this](Navigator& n, double) {
                      n.estop();
                      estop_pending_.store(false);  // the navigator has latched it
                    },
                    std::promise<void>(), nullptr});
}

void NavigatorService::fault(const std::string& reason) {
  {
    std::lock_guard motion(motion_mu_);  // like estop(): no follow() between the flag and the halt
    fault_pending_.store(true);
    if (drive_.active) drive_ = {.active = false, .velocity = {}, .since = drive_.since, .ended = "fault: " + reason};
    robot_.halt();
  }
  std::lock_guard lock(mu_);
  queue_.push_back({[this, reason](Navigator& n, double) {
                      fault_pending_.store(false);
                      n.fault(reason);
                    },
                    std::promise<void>(), nullptr});
}

void NavigatorService::drive(const robot::Velocity& v, double hold_s) {
  if (!(hold_s > 0)) throw Error("drive: the hold must be > 0 s");
  if (!std::isfinite(v.vx) || !std::isfinite(v.vy) || !std::isfinite(v.omega))
    throw Error("drive: vx, vy and omega must be finite numbers");
  const bool stop = v.vx == 0 && v.vy == 0 && v.omega == 0;
  bool pause = false;
  {
    std::lock_guard motion(motion_mu_);
    if (stop) {
      if (drive_.active) end_drive_locked("stopped by the operator");
      return;
    }
    if (halted_.load() || !running_.load()) throw Error("cannot drive: the navigator is stopping");
    if (estop_pending_.load() || status().estop) throw Error("cannot drive: the e-stop is latched (release it first)");
    if (fault_pending_.load()) throw Error("cannot drive: a fault is being handled");
    if (const std::string f = robot_.fault(); !f.empty()) throw Error("cannot drive: robot link: " + f);
    robot_.drive(v, hold_s);  // may refuse (throws): then nothing changed
    const double now = seconds_since(epoch_);
    if (!drive_.active) {
      drive_.since = now;
      pause = true;
    }
    drive_.active = true;
    drive_.velocity = v;
    drive_.ended.clear();
    drive_until_ = now + hold_s;
    drive_hold_s_ = hold_s;
  }
  if (pause) {  // navigation pauses, visibly; no caller waits (this runs on a WebSocket strand)
    std::lock_guard lock(mu_);
    queue_.push_back({[](Navigator& n, double) {
                        if (n.status().mode == NavMode::navigating) n.pause("paused: driving by hand");
                      },
                      std::promise<void>(), nullptr});
  }
}

bool NavigatorService::stop_driving(const std::string& why) {
  std::lock_guard motion(motion_mu_);
  if (!drive_.active) return false;
  end_drive_locked(why);
  return true;
}

void NavigatorService::end_drive_locked(const std::string& why) {
  drive_.active = false;
  drive_.velocity = {};
  drive_.ended = why;
  robot_.halt();
}

NavigatorService::DriveStatus NavigatorService::drive_status() const {
  std::lock_guard motion(motion_mu_);
  return drive_;
}

NavigatorStatus NavigatorService::status() const {
  std::lock_guard lock(snap_mu_);
  return status_;
}

std::shared_ptr<const PlanRecord> NavigatorService::last_plan() const {
  std::lock_guard lock(snap_mu_);
  return plan_;
}

void NavigatorService::set_listener(Listener listener) {
  std::lock_guard lock(mu_);
  listener_ = std::move(listener);
}

void NavigatorService::loop() {
  const auto period = std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(1.0 / tick_hz_));
  auto next = Clock::now();
  Seen seen;
  while (running_.load()) {
    // the barrier: a throw anywhere in a tick (the navigator, the link, the listener) halts the robot,
    // ends navigation as a fault, and the loop goes on serving commands
    guarded("navigator", [&] { step(seen); }, [&](const std::string& what) {
      {
        std::lock_guard motion(motion_mu_);
        robot_.halt();
      }
      nav_.fault("internal error on the navigator thread: " + what);
      std::lock_guard lock(snap_mu_);
      status_ = nav_.status();
    });
    next += period;
    if (next < Clock::now()) next = Clock::now();
    std::this_thread::sleep_until(next);
  }
}

void NavigatorService::step(Seen& seen) {
  if (const auto f = robot_.latest_frame(); f && f->stamp != seen.frame) {
    seen.frame = f->stamp;  // first: a frame that throws is not fed again and again
    nav_.on_frame(f->image, f->stamp);
  }
  if (const auto p = robot_.latest_pose(); p && p->second != seen.pose) {
    seen.pose = p->second;
    nav_.on_odometry(p->first, p->second);
  }
  if (const auto s = robot_.latest_scan(); s && s->stamp != seen.scan) {
    seen.scan = s->stamp;
    nav_.on_scan(*s, s->stamp);
  }
  std::deque<Queued> commands;
  Listener listener;
  {
    std::lock_guard lock(mu_);
    commands.swap(queue_);
    listener = listener_;
  }
  std::vector<std::exception_ptr> results(commands.size());
  for (std::size_t i = 0; i < commands.size(); ++i) {
    if (commands[i].claimed && commands[i].claimed->exchange(true)) {  // withdrawn: its caller was told it failed
      results[i] = std::make_exception_ptr(Error("withdrawn"));
      continue;
    }
    try {
      commands[i].command(nav_, seconds_since(epoch_));
    } catch (...) {
      results[i] = std::current_exception();
    }
  }
  if (!commands.empty()) {  // a caller returning from call() sees the state its command made
    std::lock_guard lock(snap_mu_);
    status_ = nav_.status();
  }
  for (std::size_t i = 0; i < commands.size(); ++i)
    results[i] ? commands[i].done.set_exception(results[i]) : commands[i].done.set_value();
  // A link fault (a dead peer, stale sensors) ends navigation; the link has stopped the robot itself.
  const std::string link_fault = robot_.fault();
  if (!link_fault.empty()) nav_.fault("robot link: " + link_fault);
  const double now = seconds_since(epoch_);
  const MotionCommand c = nav_.tick(now);
  {
    std::lock_guard motion(motion_mu_);
    if (drive_.active) {  // driving by hand owns the motion: no plan moves the robot, no tick halts it
      if (!link_fault.empty())
        end_drive_locked("robot link: " + link_fault);
      else if (!(now < drive_until_))
        end_drive_locked("the dead-man: no drive command within " + fixed_s(drive_hold_s_) + " s");
    } else {
      if (c.kind == MotionCommand::Kind::follow) {
        if (const std::string f = robot_.fault(); !f.empty()) {
          nav_.fault("robot link: " + f);  // it failed during the plan: the plan is not followed
        } else if (!estop_pending_.load() && !fault_pending_.load() && !halted_.load()) {
          robot_.follow(c.waypoints);
        }
      }
      if (c.kind == MotionCommand::Kind::stop) robot_.halt();
      if (nav_.status().mode != NavMode::navigating && c.kind != MotionCommand::Kind::stop) robot_.halt();
    }
  }
  const NavigatorStatus s = nav_.status();
  const auto plan = nav_.last_plan();
  {
    std::lock_guard lock(snap_mu_);
    status_ = s;
    plan_ = plan;
  }
  const std::vector<NavEvent> events = nav_.take_events();
  const bool changed = plan != notified_plan_ || s.mode != notified_.mode || s.reason != notified_.reason ||
                       s.estop != notified_.estop || !events.empty();
  notified_ = s;  // before the listener: a listener that throws is not called again for the same change
  notified_plan_ = plan;
  if (changed && listener) listener(s, plan, events);
}

}  // namespace relnwm::server
