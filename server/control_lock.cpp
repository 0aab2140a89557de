#include "server/control_lock.hpp"

#include "engine/core/error.hpp"
#include "server/http/auth.hpp"

namespace relnwm::server {

ControlLock::ControlLock(double lease_s) : lease_s_(lease_s) {
  if (!(lease_s > 0)) throw Error("control: lease_s must be > 0");
}

ControlLock::Result ControlLock::acquire(const std::string& name, const std::string& presented, bool force,
                                         double now) {
  std::lock_guard lock(mu_);
  const bool mine = valid(now) && http::constant_time_equal(presented, lease_);
  if (valid(now) && !mine && !force) return {false, "", holder_, expires_ - now};
  if (!mine) lease_ = http::random_token();
  holder_ = name.empty() ? "anonymous" : name;
  expires_ = now + lease_s_;
  return {true, lease_, holder_, lease_s_};
}

bool ControlLock::release(const std::string& presented, double now) {
  std::lock_guard lock(mu_);
  if (valid(now) && !http::constant_time_equal(presented, lease_)) return false;
  lease_.clear();
  holder_.clear();
  return true;
}

bool ControlLock::permits(const std::string& presented, double now) const {
  std::lock_guard lock(mu_);
  return !valid(now) || http::constant_time_equal(presented, lease_);
}

ControlLock::Snapshot ControlLock::snapshot(double now) const {
  std::lock_guard lock(mu_);
  if (!valid(now)) return {};
  return {true, holder_, expires_ - now};
}

bool ControlLock::take_expired(double now) {
  std::lock_guard lock(mu_);
  if (lease_.empty() || now < expires_) return false;
  lease_.clear();
  holder_.clear();
  return true;
}

}  // namespace relnwm::server
