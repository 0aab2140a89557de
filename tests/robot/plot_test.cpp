#include "robot/plot.hpp"

#include <gtest/gtest.h>

#include <filesystem>

#include "robot/image_io.hpp"
#include "tests/test_util.hpp"

namespace relnwm::robot {
namespace {

constexpr Rgb8 kGreen{0, 200, 0}, kRed{220, 0, 0};

// Pixels of exactly `c` in rows [r0, r1) and columns [c0, c1).
int count(const std::vector<std::uint8_t>& rgb, int width, Rgb8 c, int r0, int r1, int c0, int c1) {
  int n = 0;
  for (int r = r0; r < r1; ++r)
    for (int x = c0; x < c1; ++x) {
      const auto* p = &rgb[(static_cast<std::size_t>(r) * width + x) * 3];
      n += p[0] == c[0] && p[1] == c[1] && p[2] == c[2];
    }
  return n;
}

TEST(Plot, TrajectoryGridPutsForwardUpAndLeftLeft) {
  TrajectoryPanel forward{.title = "forward", .series = {{{{1, 0}, {2, 0}, {3, 0}}, kGreen}}};
  TrajectoryPanel left{.title = "left", .series = {{{{0.5, 1}, {0.5, 2}, {0.5, 3}}, kRed}}};
  const std::vector<TrajectoryPanel> panels = {forward, left, forward};
  const TrajectoryGridOptions o{.columns = 2, .panel_size = 128, .legend = {{"a", kGreen}}};
  int w = 0, h = 0;
  const auto rgb = draw_trajectory_grid(panels, o, w, h);
  // 2 columns, 2 rows of 128 px with 6 px gaps, a 28 px legend
  EXPECT_EQ(w, 6 + 2 * (128 + 6));
  EXPECT_EQ(h, 28 + 6 + 2 * (128 + 6));
  ASSERT_EQ(rgb.size(), static_cast<std::size_t>(w) * h * 3);
  const int y0 = 28 + 6, x0 = 6, x1 = 6 + 134;
  // panel 0: green, straight up from the robot (dark triangle) near the bottom, along the centre column
  const int all = count(rgb, w, kGreen, y0, y0 + 128, x0, x0 + 128);
  EXPECT_GT(all, 40);
  EXPECT_EQ(count(rgb, w, kGreen, y0, y0 + 128, x0 + 56, x0 + 72), all);
  EXPECT_GT(count(rgb, w, kGreen, y0, y0 + 50, x0, x0 + 128), 10);  // the far end, 3 forward, near the top
  EXPECT_GT(count(rgb, w, {30, 30, 30}, y0 + 100, y0 + 128, x0 + 56, x0 + 72), 10);
  EXPECT_EQ(count(rgb, w, {30, 30, 30}, y0 + 20, y0 + 90, x0, x0 + 128), 0);  // below the title
  // panel 1: red, in its left half
  const int l = count(rgb, w, kRed, y0, y0 + 128, x1, x1 + 64), r = count(rgb, w, kRed, y0, y0 + 128, x1 + 64, x1 + 128);
  EXPECT_GT(l, 20);
  EXPECT_LT(r, l / 4);
  // the fourth cell stays background
  EXPECT_EQ(count(rgb, w, kGreen, y0 + 134, y0 + 262, x1, x1 + 128), 0);
}

TEST(Plot, WritesADecodablePng) {
  test::TempDir dir;
  const std::vector<TrajectoryPanel> panels = {{.title = "t", .series = {{{{1, 0.2}, {2, 0.1}}, kGreen}}}};
  write_trajectory_grid(dir.file("g.png"), panels);
  const auto img = load_image(dir.file("g.png"));
  EXPECT_EQ(img.width, 6 + 256 + 6);
  EXPECT_EQ(img.height, 6 + 256 + 6);  // no legend
  RELNWM_EXPECT_THROW_MESSAGE(write_trajectory_grid(dir.file("e.png"), std::vector<TrajectoryPanel>{}), Error, "no panels");
  RELNWM_EXPECT_THROW_MESSAGE(write_trajectory_grid(dir.file("nope/e.png"), panels), Error, "nope/e.png");
}

}  // namespace
}  // namespace relnwm::robot
