#include "server/control_lock.hpp"

#include <gtest/gtest.h>

#include "engine/core/error.hpp"

namespace relnwm::server {
namespace {

TEST(ControlLock, FreeLockPermitsEveryoneAndIsTaken) {
  ControlLock lock(10);
  EXPECT_TRUE(lock.permits("", 0));
  const auto a = lock.acquire("ui", "", false, 0);
  ASSERT_TRUE(a.granted);
  EXPECT_EQ(a.holder, "ui");
  EXPECT_EQ(a.lease.size(), 32u);
  EXPECT_TRUE(lock.permits(a.lease, 1));
  EXPECT_FALSE(lock.permits("", 1));
  EXPECT_FALSE(lock.permits("not-the-lease", 1));
  const auto snap = lock.snapshot(4);
  EXPECT_TRUE(snap.held);
  EXPECT_EQ(snap.holder, "ui");
  EXPECT_DOUBLE_EQ(snap.expires_in_s, 6);
}

TEST(ControlLock, OthersAreRefusedUntilForceOrExpiry) {
  ControlLock lock(10);
  const auto a = lock.acquire("alice", "", false, 0);
  const auto b = lock.acquire("bob", "", false, 2);
  EXPECT_FALSE(b.granted);
  EXPECT_EQ(b.holder, "alice");
  EXPECT_DOUBLE_EQ(b.expires_in_s, 8);
  const auto forced = lock.acquire("bob", "", true, 3);
  ASSERT_TRUE(forced.granted);
  EXPECT_NE(forced.lease, a.lease);
  EXPECT_FALSE(lock.permits(a.lease, 3));  // alice lost it
  EXPECT_FALSE(lock.acquire("alice", a.lease, false, 4).granted);
  // after expiry anyone may go ahead, and a new lease is a new id
  EXPECT_TRUE(lock.permits("", 13.5));
  const auto c = lock.acquire("carol", forced.lease, false, 14);
  ASSERT_TRUE(c.granted);
  EXPECT_NE(c.lease, forced.lease);
}

TEST(ControlLock, RenewKeepsTheLeaseAndExtendsIt) {
  ControlLock lock(10);
  const auto a = lock.acquire("ui", "", false, 0);
  const auto r = lock.acquire("ui", a.lease, false, 8);
  ASSERT_TRUE(r.granted);
  EXPECT_EQ(r.lease, a.lease);
  EXPECT_FALSE(lock.permits("", 17));  // 8 + 10
  EXPECT_TRUE(lock.permits("", 18.5));
}

TEST(ControlLock, ReleaseOnlyByTheHolder) {
  ControlLock lock(10);
  const auto a = lock.acquire("ui", "", false, 0);
  EXPECT_FALSE(lock.release("someone-else", 1));
  EXPECT_FALSE(lock.permits("", 1));
  EXPECT_TRUE(lock.release(a.lease, 1));
  EXPECT_TRUE(lock.permits("", 1));
  EXPECT_FALSE(lock.take_expired(100));  // released, not lapsed
}

TEST(ControlLock, ALapsedLeaseIsReportedOnce) {
  ControlLock lock(2);
  lock.acquire("ui", "", false, 0);
  EXPECT_FALSE(lock.take_expired(1.9));
  EXPECT_TRUE(lock.take_expired(2.1));
  EXPECT_FALSE(lock.take_expired(3));
  EXPECT_FALSE(lock.snapshot(3).held);
}

TEST(ControlLock, LeaseMustBePositive) { EXPECT_THROW(ControlLock(0), Error); }

}  // namespace
}  // namespace relnwm::server
