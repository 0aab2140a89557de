// Tests that VitEncoder::forward allocates nothing: this executable replaces malloc and friends for
// the whole process (libstdc++, libgomp and Eigen included) and counts calls while a guard is active.
#include <gtest/gtest.h>

#include <atomic>
#include <cstdlib>
#include <functional>

#include "engine/vit_encoder.hpp"
#include "tests/test_util.hpp"

extern "C" {
void* __libc_malloc(std::size_t);
void* __libc_calloc(std::size_t, std::size_t);
void* __libc_realloc(void*, std::size_t);
void* __libc_memalign(std::size_t, std::size_t);
void __libc_free(void*);
}

namespace {
std::atomic<bool> g_counting{false};
std::atomic<long> g_allocations{0};
inline void count() {
  if (g_counting.load(std::memory_order_relaxed)) g_allocations.fetch_add(1, std::memory_order_relaxed);
}
}  // namespace

extern "C" {
void* malloc(std::size_t n) {
  count();
  return __libc_malloc(n);
}
void* calloc(std::size_t a, std::size_t b) {
  count();
  return __libc_calloc(a, b);
}
void* realloc(void* p, std::size_t n) {
  count();
  return __libc_realloc(p, n);
}
void* memalign(std::size_t a, std::size_t n) {
  count();
  return __libc_memalign(a, n);
}
void* aligned_alloc(std::size_t a, std::size_t n) {
  count();
  return __libc_memalign(a, n);
}
int posix_memalign(void** p, std::size_t a, std::size_t n) {
  count();
  *p = __libc_memalign(a, n);
  return *p ? 0 : 12;  // ENOMEM
}
void free(void* p) { __libc_free(p); }
}

namespace relnwm::engine {
namespace {

long allocations_during(const std::function<void()>& f) {
  g_allocations = 0;
  g_counting = true;
  f();
  g_counting = false;
  return g_allocations.load();
}

TEST(VitEncoderAlloc, TheCounterSeesAllocations) {
  // guards against a counter that cannot fail
  static void* volatile sink;
  EXPECT_GE(allocations_during([] { sink = std::malloc(1000); }), 1);
  std::free(sink);
}

TEST(VitEncoderAlloc, ForwardAllocatesNothing) {
  VitConfig c;
  c.depth = 2;  // the full width, fewer blocks: the same code path, faster
  const VitEncoder enc(c, init_vit_weights(c, 1));
  for (int threads : {1, 2}) {
    VitWorkspace ws(enc, {.max_batch = 2, .max_height = 224, .max_width = 224, .threads = threads});
    const auto px = test::random_normal(2 * 3 * 224 * 224, 2);
    const std::span<const float> one(px.data(), 3 * 224 * 224);
    enc.forward(px, 2, 224, 224, ws);  // warm-up: OpenMP creates its thread team once
    enc.forward(one, 1, 224, 224, ws);
    EXPECT_EQ(allocations_during([&] { enc.forward(px, 2, 224, 224, ws); }), 0) << threads << " threads, batch 2";
    EXPECT_EQ(allocations_during([&] { enc.forward(one, 1, 224, 224, ws); }), 0) << threads << " threads, batch 1";
    // a smaller, non-square image on the same workspace
    const std::span<const float> wide(px.data(), 3 * 112 * 160);
    enc.forward(wide, 1, 112, 160, ws);
    EXPECT_EQ(allocations_during([&] { enc.forward(wide, 1, 112, 160, ws); }), 0) << threads << " threads, 112x160";
  }
}

}  // namespace
}  // namespace relnwm::engine
