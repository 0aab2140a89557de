// The control lock (issue 5 §4): one client at a time commands the robot. A client takes a lease
// (a random id) and renews it; while it is valid, control requests without it are refused, and
// the holder may be forced out (the UI asks first). A lease that lapses while the robot navigates
// is the operator's link going away: the caller stops the robot (expired() reports it once).
// Time is passed in, never read. Thread-safe.
//
//   ControlLock lock(15.0);
//   auto r = lock.acquire("ui", presented_lease, force, now);  // r.granted, r.lease, r.holder
//   if (!lock.permits(presented_lease, now)) → 409
#pragma once
#include <mutex>
#include <optional>
#include <string>

namespace relnwm::server {

class ControlLock {
 public:
  explicit ControlLock(double lease_s);

  struct Result {
    bool granted = false;
    std::string lease;   // granted: the lease to present
    std::string holder;  // whoever holds the lock after the call
    double expires_in_s = 0;
  };
  /// Takes the lock when it is free, renews it when `presented` is the current lease, takes it
  /// over with `force`; otherwise not granted (holder and expiry say who has it).
  Result acquire(const std::string& name, const std::string& presented, bool force, double now);
  /// Releases it when `presented` is the current lease (or nobody holds it); false otherwise.
  bool release(const std::string& presented, double now);
  /// May a control request carrying `presented` (possibly empty) go ahead? Yes when nobody holds
  /// a valid lease, or when it is that lease.
  bool permits(const std::string& presented, double now) const;

  struct Snapshot {
    bool held = false;
    std::string holder;
    double expires_in_s = 0;
  };
  Snapshot snapshot(double now) const;
  /// True once for a lease that lapsed (not released) since the last call: the caller stops the robot.
  bool take_expired(double now);
  double lease_s() const { return lease_s_; }

 private:
  bool valid(double now) const { return !lease_.empty() && now < expires_; }
  double lease_s_;
  mutable std::mutex mu_;
  std::string lease_, holder_;
  double expires_ = 0;
};

}  // namespace relnwm::server
