// Planar rigid motions (SE(2)) and the trajectory metrics of ../shared/spec/world-model.md §8.
//
// A Pose2 named T_a_b is frame b expressed in frame a (b's origin and heading seen from a); then
// compose(T_a_b, T_b_c) = T_a_c, inverse(T_a_b) = T_b_a and between(T_w_a, T_w_b) = T_a_b. An action
// a_t of spec §2 is T_t_{t+1}: the robot's displacement from frame t to t+1 in the frame at t
// (x forward, y left, θ counter-clockwise), so integrating actions gives T_start_k.
//
//   Pose2 T_world_robot{1.0, 2.0, 0.5};
//   auto trajectory = integrate({}, deltas);   // T_origin_k for k = 1..N (the origin excluded)
//   double ate = ate_rmse(planned, truth);     // no alignment
#pragma once

#include <span>
#include <vector>

namespace relnwm::engine {

/// A planar pose or displacement: translation (x, y) and heading theta in radians, in [-π, π)
/// whenever it comes out of these functions.
struct Pose2 {
  double x = 0.0;
  double y = 0.0;
  double theta = 0.0;
};

/// The angle equal to `radians` modulo 2π in [-π, π) (so +π maps to -π).
double wrap_angle(double radians);

/// T_a_c from T_a_b and T_b_c.
Pose2 compose(const Pose2& T_a_b, const Pose2& T_b_c);

/// T_b_a from T_a_b.
Pose2 inverse(const Pose2& T_a_b);

/// T_a_b from T_w_a and T_w_b: where b is as seen from a (the displacement of b in a's frame).
Pose2 between(const Pose2& T_w_a, const Pose2& T_w_b);

/// Cumulative poses T_w_k = T_w_start ∘ d_1 ∘ … ∘ d_k for k = 1..N, the start excluded:
/// out[k-1] is the pose after the k-th displacement. `out` must hold deltas.size() poses.
void integrate(const Pose2& T_w_start, std::span<const Pose2> deltas, std::span<Pose2> out);
std::vector<Pose2> integrate(const Pose2& T_w_start, std::span<const Pose2> deltas);

/// Absolute trajectory error: sqrt(mean_i ‖p̂_i − p_i‖²) over the positions, no alignment (the NWM
/// protocol). Headings are ignored. Both trajectories must have the same non-zero length.
double ate_rmse(std::span<const Pose2> estimate, std::span<const Pose2> reference);

/// Relative pose error (translation, delta 1 frame): sqrt(mean_i ‖(p̂_{i+1} − p̂_i) − (p_{i+1} − p_i)‖²)
/// over the N−1 consecutive pairs, no alignment, headings ignored (as evo computes it with the NWM
/// protocol's constant orientations). Both trajectories must have the same length ≥ 2.
double rpe_rmse(std::span<const Pose2> estimate, std::span<const Pose2> reference);

}  // namespace relnwm::engine
