// The navigator: the sense → plan → act loop and its state machine (ARCHITECTURE.md, spec §7).
// It owns the history ring (T encoded frames at the model's frame rate), the goal state, the
// planner and its warm start, arrival detection and the watchdogs. Time is passed in, never read,
// so the same code runs on the robot (wall-clock seconds) and in `relnwm eval navigate` (simulated
// seconds). Plans are computed by a PlanExecutor while the navigator goes on encoding frames; a
// plan starts from the newest context with the steps the robot executes meanwhile fixed, and its
// waypoints continue the current ones (docs/design/navigator.md).
//
//   Navigator nav(config, encoder, model, std::make_unique<ThreadPlanExecutor>());
//   nav.set_goal(photo);  nav.start(now);
//   loop: nav.on_frame(image, stamp); nav.on_odometry(pose, stamp);
//         MotionCommand c = nav.tick(now);   // follow waypoints (odometry frame), stop, or nothing
//
// Not thread-safe: one thread (the navigator's) calls everything; others post to it. The
// executor's job touches only the planner, the rollouts and the plan it was given.
#pragma once

#include <deque>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "engine/cem_planner.hpp"
#include "engine/se2.hpp"
#include "engine/vit_encoder.hpp"
#include "engine/world_model.hpp"
#include "engine/world_model_rollout.hpp"
#include "robot/frame.hpp"
#include "robot/image_io.hpp"
#include "server/plan_executor.hpp"
#include "server/topo_memory.hpp"

namespace relnwm::server {

/// What navigating is doing: looking around (scan: a full circle before the first plan, or with the
/// memory four stops at each new place), turning to the heading that looked most like the goal
/// (turn), planning with the world model (plan), checking an arrival (verify), or walking a route
/// of the memory to a frontier or to a place where the goal was seen (explore).
enum class NavPhase { scan, turn, plan, verify, explore };
constexpr std::array<std::pair<NavPhase, std::string_view>, 5> enum_table(NavPhase) {
  return {{{NavPhase::scan, "scan"},
           {NavPhase::turn, "turn"},
           {NavPhase::plan, "plan"},
           {NavPhase::verify, "verify"},
           {NavPhase::explore, "explore"}}};
}

enum class NavMode { idle, navigating, paused, arrived, stopped, fault };
constexpr std::array<std::pair<NavMode, std::string_view>, 6> enum_table(NavMode) {
  return {{{NavMode::idle, "idle"},
           {NavMode::navigating, "navigating"},
           {NavMode::paused, "paused"},
           {NavMode::arrived, "arrived"},
           {NavMode::stopped, "stopped"},
           {NavMode::fault, "fault"}}};
}

struct NavigatorConfig {
  engine::PlannerConfig planner;
  int execute_steps = 2;            // steps of a plan executed before the next plan
  double arrival_energy = 0.05;     // 1 − cos(current, goal) at or below which the goal is reached
  int arrival_frames = 1;           // ... in this many consecutive history frames: a candidate arrival
  double arrival_look_deg = 0;      // a candidate is verified by turning +-this in place (0: declared at once)
  double arrival_confirm_energy = 0;  // ... the look-around's lowest energy at or below this (0: arrival_energy)
  int arrival_min_inliers = 0;      // ... and its view matched to the goal photo with this many homography inliers (0: off)
  double arrival_max_zoom = 1.2;    // ... at a zoom within [1/this, this] (the same distance to the scene)
  double arrival_max_baseline = 0.5;    // ... and a translation of at most this times the scene's distance
  int arrival_min_goal_features = 50;   // ... checked only when the goal photo has this many ORB features
  double camera_hfov_deg = 90;      // the camera's horizontal field of view (the geometric check's heading)
  bool scan_on_start = true;        // look around before the first plan (docs/design/navigator.md)
  double scan_yaw_rate_rps = 0.8;   // turn rate of the scan and of the turn after it
  double rescan_after_s = 10.0;     // planning this long without a new lowest energy: look around again (0: never)
  double camera_timeout_s = 1.0;    // navigating: no frame for this long stops the robot
  double odometry_timeout_s = 0.5;  // navigating: no odometry for this long stops the robot
  double plan_timeout_s = 3.0;      // navigating: no new plan for this long stops the robot
  int image_size = 0;               // encoder input side; 0: the model's grid x the encoder's patch size
  int threads = 0;                  // rollouts; 0 = every CPU this process may use
  int encoder_threads = 1;          // perception's encoder (0 = as threads)
  engine::Precision precision = engine::Precision::fp32;  // the products of the encoder and the rollouts
  MemoryConfig memory;              // places, views and frontiers (docs/design/exploration.md)

  template <class V>
  void visit(V& v) {
    v("planner", planner, "CEM planner (spec §7)");
    v("memory", memory, "the topological memory and exploration (docs/design/exploration.md)");
    v("execute_steps", execute_steps, "steps of each plan executed before the next plan");
    v("arrival_energy", arrival_energy, "1 - cos(current observation, goal) at or below which the goal counts as reached");
    v("arrival_frames", arrival_frames,
      "consecutive history frames (one per planner step) that must be at or below arrival_energy (a look-alike view rarely persists)");
    v("arrival_look_deg", arrival_look_deg,
      "verified arrival: on a candidate, stop and turn in place from -this to +this degrees around the heading; arrived when "
      "the lowest goal energy seen is at or below arrival_confirm_energy, else planning goes on (0: arrived on the candidate)");
    v("arrival_confirm_energy", arrival_confirm_energy,
      "verified arrival: the look-around's lowest energy must be at or below this (0: arrival_energy)");
    v("arrival_min_inliers", arrival_min_inliers,
      "verified arrival: the look-around's best view must also match the goal photo geometrically (ORB features, RANSAC "
      "homography) with at least this many inliers (0: no geometric check)");
    v("arrival_max_zoom", arrival_max_zoom,
      "verified arrival, geometric check: the homography's zoom at the goal view's centre must be within [1/this, this] "
      "(a view from metres behind or ahead sees the scene smaller or larger)");
    v("arrival_max_baseline", arrival_max_baseline,
      "verified arrival, geometric check: the homography's translation over the matched plane's distance (|t|/d of its "
      "decompositions, the smallest) must be at most this: a turn on the spot is ~0, 1 m sideways of a wall 4 m away 0.25 "
      "(0: not checked)");
    v("arrival_min_goal_features", arrival_min_goal_features,
      "verified arrival, geometric check: made only when the goal photo has at least this many ORB features (a bare wall "
      "or a dark corner has too few to match reliably; then the energy decides alone)");
    v("camera_hfov_deg", camera_hfov_deg, "the camera's horizontal field of view (degrees; the geometric check's heading)");
    v("scan_on_start", scan_on_start,
      "on start, turn in place a full circle and face the heading whose view was most like the goal before the first plan "
      "(the planner's horizon cannot find a goal behind the robot)");
    v("rescan_after_s", rescan_after_s,
      "with scan_on_start: while planning, no new lowest goal energy (by 0.01) for this long starts another look-around "
      "(lost, or at the goal facing away; s, 0 = never)");
    v("scan_yaw_rate_rps", scan_yaw_rate_rps, "yaw rate of the scan and of the turn after it (rad/s, at most planner.max_yaw_rate_rps)");
    v("camera_timeout_s", camera_timeout_s, "while navigating, no camera frame for this long stops the robot (s)");
    v("odometry_timeout_s", odometry_timeout_s, "while navigating, no odometry for this long stops the robot (s)");
    v("plan_timeout_s", plan_timeout_s, "while navigating, no new plan for this long stops the robot (s)");
    v("image_size", image_size, "encoder input size (pixels); 0 = the model's grid x the encoder's patch size (224 for ViT-S/16)");
    v("threads", threads, "threads of the plan's rollouts (0: every CPU the process may use: affinity, cgroup quota)");
    v("encoder_threads", encoder_threads,
      "threads of the perception encoder, which runs beside the rollouts (0: as threads; 1 keeps it off OpenMP barriers "
      "that the rollouts' threads would stall)");
    v("precision", precision,
      "matrix products of the encoder and the rollouts: fp32; bf16 (bfloat16 inputs and weights, fp32 accumulation: "
      "x86 native builds on AVX512-BF16 CPUs); fp16 (half-precision FMLA, fp32 every 32 k: aarch64 CPUs with Armv8.2-A "
      "FP16, as the Jetson Orin) (docs/design/precision.md)");
  }
  void validate() const;
};

using robot::Waypoint;

/// A second encoder that decides what looks like the goal — the goal energy of arrival, of the
/// look-arounds and of the stuck clock — while the world model plans on its own encoder's states
/// (docs/design/recognition.md). Without one the goal energy is taken on the model's states.
struct Recognizer {
  const engine::VitEncoder* encoder = nullptr;  // must outlive the navigator
  int image_size = 224;                         // its input side
  int state_pool = 1;                           // its patch grid pooled by this before the cosine
};

/// What the motion layer should do after a tick.
struct MotionCommand {
  enum class Kind { none, follow, stop };
  Kind kind = Kind::none;
  std::vector<Waypoint> waypoints;  // follow
  std::string reason;               // stop
};

/// The latest plan with what the UI draws, in the robot frame at plan time and in odometry.
struct PlanRecord {
  engine::Plan plan;
  engine::Pose2 origin;             // T_odom_robot at the newest context frame
  std::vector<Waypoint> waypoints;  // what was sent (the whole plan, less the steps already due), odometry frame
  double stamp = 0;                 // the newest context frame's stamp
  double t0 = 0;                    // when the robot is at the origin: stamp, or when it was used if the robot stood
  double encode_ms = 0;             // the newest frame's encoding
  int index = 0;                    // plans since start
  int committed = 0;                // first steps fixed: the robot executed them while this plan was computed
  double started = 0;               // when it was started (the navigator's clock)
  double latency_s = 0;             // from its start until its waypoints were sent
  double frame_age_s = 0;           // the newest context frame's age when it started
};

/// The memory as the API and the UI show it (odometry frame).
struct MemorySnapshot {
  struct Node {
    int id = 0;
    double x = 0, y = 0;
    std::vector<float> energy;  // per heading (2: not seen)
    std::vector<float> free_m;  // per heading (-1: unknown)
    std::vector<char> frontier; // per heading
  };
  int headings = 4;
  std::vector<Node> nodes;
  std::vector<std::pair<int, int>> edges;
  int current = -1;
  std::string target;          // "frontier" | "goal" | "" (what the robot is walking to or planning toward)
  int target_node = -1, target_bin = -1;
};

/// A snapshot of the navigator for the API.
struct NavigatorStatus {
  NavMode mode = NavMode::idle;
  NavPhase phase = NavPhase::plan;  // while navigating
  bool estop = false;
  std::string reason;  // why the mode was entered (stop, fault, arrival)
  std::optional<engine::Pose2> pose;
  double pose_stamp = 0;
  double frame_stamp = 0;
  bool has_goal = false;
  std::optional<float> goal_energy;  // 1 − cos(newest history frame, goal)
  int history_frames = 0;
  double history_stamp = 0;  // the newest history frame's stamp (goal_energy is of that frame)
  int plans = 0;
  double last_plan_ms = 0;
  double last_encode_ms = 0;
  bool planning = false;          // a plan is being computed
  // real time: how plans keep up with the robot (docs/design/navigator.md)
  double plan_interval_s = 0;     // median gap between the last plans' waypoints
  double plan_latency_s = 0;      // the last plan: from its start until its waypoints were sent
  double frame_age_s = 0;         // the last plan: the newest context frame's age when it started
  int committed_steps = 0;        // the last plan: first steps fixed (executed while it was computed)
  bool planner_behind = false;    // plans take longer than the steps a plan executes (execute_steps)
  int plan_extensions = 0;        // times the followed plan ran out before the next could arrive (its last step repeated), since start
  double navigating_s = 0;        // time navigating since the last start
  double still_s = 0;             // ... of which the robot stood still
  std::array<double, 5> phase_s{};  // ... in each NavPhase (scan turn plan verify explore)
  // the loop's own cost (wall clock, since construction): every tick, and of it the memory's work
  double tick_ms = 0, memory_ms = 0;
  int encoded_frames = 0;
  std::shared_ptr<const MemorySnapshot> memory;  // with the memory enabled
};

/// A navigator transition for the log and the counters: start, phase changes, arrival, stop,
/// pause, fault, e-stop, and the planner falling behind or catching up.
struct NavEvent {
  std::string event;   // started resumed scan turn plan verify explore arrived arrival_rejected stopped paused fault estop
                       // planner_behind planner_caught_up; with the memory: recognised frontier route_blocked
  std::string reason;  // why (a fault's reason, the arrival's energy); may be empty
};

class Navigator {
 public:
  /// `encoder` and `model` must outlive the navigator. Throws relnwm::Error when they do not fit
  /// together or the config is invalid. Without an executor plans are computed inside tick() and
  /// used at once (a frozen clock: tests). With a recognizer the arrival_* thresholds are on its energy.
  Navigator(NavigatorConfig config, const engine::VitEncoder& encoder, const engine::WorldModel& model,
            std::unique_ptr<PlanExecutor> executor = nullptr, std::optional<Recognizer> recognizer = std::nullopt);
  ~Navigator();

  // ---- operator commands (relnwm::Error when refused, with the reason) ----
  /// Encodes the goal photo. While navigating, the new goal takes over at the next plan.
  void set_goal(const robot::RgbImage& image);
  void clear_goal();
  /// idle/paused/arrived/stopped/fault → navigating. Needs a goal and no latched e-stop.
  void start(double now);
  void pause(const std::string& reason = "paused by the operator");
  void resume(double now);
  void stop(const std::string& reason = "operator stop");
  /// Always allowed: stops now and latches until release_estop().
  void estop();
  /// Something failed (the robot link: a dead peer, stale sensors; an internal error): navigating or
  /// paused → fault with `reason` as it is; the next tick returns a stop. Other modes are kept.
  void fault(const std::string& reason);
  void release_estop();

  // ---- sensors ----
  void on_frame(const robot::RgbImage& frame, double stamp);
  void on_odometry(const engine::Pose2& pose, double stamp);
  /// A range scan (robot frame at `stamp`): the memory's open directions. Optional: without scans
  /// every unvisited direction is a frontier until a walk into it fails.
  void on_scan(const robot::Scan& scan, double stamp);

  /// One pass of the loop at time `now`: watchdogs, history (encodes a frame when one is due),
  /// arrival, and a new plan when one is due. Returns a stop once after the robot must stop.
  MotionCommand tick(double now);

  NavigatorStatus status() const;
  std::shared_ptr<const PlanRecord> last_plan() const { return last_plan_; }
  /// The transitions since the last call, oldest first (each is also a log line).
  std::vector<NavEvent> take_events();
  const NavigatorConfig& config() const { return config_; }
  /// 1 − mean_i cos(a_i, b_i) over the tokens of two states [M, Ds].
  static float energy(std::span<const float> a, std::span<const float> b, int tokens, int dim);

 private:
  struct History;
  void enter(NavMode mode, const std::string& reason);
  MotionCommand tick_inner(double now);
  bool encode_due(double now) const;
  void encode_latest();
  /// The image's state [M, Ds] (preprocess, encode, pool); false if any value is not finite.
  bool encode(const robot::RgbImage& image, std::span<float> state);
  struct Recognition;
  /// The goal energy of the newest history frame: on its recognizer state with a recognizer, else on
  /// its model state; nullopt without one.
  std::optional<float> newest_energy() const;
  struct Pending;
  /// Starts a plan from the newest context; may return the followed path extended (planner behind).
  MotionCommand begin_plan(double now);
  /// Uses the finished plan: its waypoints, or nothing when navigation moved on meanwhile.
  MotionCommand finish_plan(double now);
  /// Waypoints of `rec`'s best trajectory, steps [1, steps] (beyond the horizon: its last action
  /// repeated), step k due at rec.t0 + k steps; the ones due after `now` (at least the last).
  std::vector<Waypoint> waypoints_of(const PlanRecord& rec, int steps, double now) const;
  void event(const std::string& name, const std::string& reason = {});
  void set_phase(NavPhase phase);
  /// The scan and the turn after it: one rotation command per new history frame.
  MotionCommand look_around(double now, bool encoded);
  void begin_scan();
  /// The odometry pose at time t, interpolated between the samples around it (the newest or the
  /// oldest beyond them): a frame's pose is where the camera was when it was taken, not when it
  /// was encoded.
  engine::Pose2 pose_at(double t) const;

  NavigatorConfig config_;
  std::unique_ptr<PlanExecutor> executor_;
  const engine::VitEncoder& encoder_;
  const engine::WorldModel& model_;
  engine::VitWorkspace ws_;
  engine::WorldModelRollout rollout_;
  engine::CemPlanner planner_;
  std::unique_ptr<History> history_;
  std::vector<float> pixels_, goal_;
  std::unique_ptr<Recognition> recognition_;  // with a recognizer
  bool recognition_has_newest_ = false;       // its state is the newest history frame's
  bool has_goal_ = false;
  NavMode mode_ = NavMode::idle;
  bool estop_ = false;
  bool motion_ = false;  // the motion layer follows our waypoints: leaving navigating must stop it
  std::string reason_;
  std::optional<robot::RgbImage> frame_;
  double frame_stamp_ = -1e300;
  bool frame_new_ = false;
  std::optional<engine::Pose2> pose_;
  double pose_stamp_ = -1e300;
  std::deque<std::pair<double, engine::Pose2>> odometry_;  // the last 2 s, oldest first
  double started_ = 0, last_command_time_ = 0;  // the last plan or scan command
  bool planned_since_start_ = false;
  bool fresh_goal_ = true;  // the planner was reset: the next plan starts cold, no warm-start shift
  int plans_ = 0;
  double last_plan_ms_ = 0, last_encode_ms_ = 0;
  std::optional<float> goal_energy_;
  int frames_below_ = 0;  // consecutive history frames at or below arrival_energy
  std::shared_ptr<const PlanRecord> last_plan_;
  std::unique_ptr<Pending> pending_;  // the plan being computed (the executor's job owns it meanwhile)
  std::uint64_t generation_ = 0;      // bumped when a plan in progress no longer applies (goal, start, scan, stop)
  bool following_ = false;            // the robot follows last_plan_'s waypoints
  int followed_steps_ = 0;            // ... steps 1..this of it (more when extended)
  double latency_estimate_s_ = 0;     // what the next plan is expected to take until it is used
  bool behind_ = false;
  int extensions_ = 0;
  std::deque<double> plan_times_;     // when the last plans' waypoints were sent
  double navigating_s_ = 0, still_s_ = 0;
  std::array<double, 5> phase_s_{};
  std::vector<NavEvent> events_;
  double now_ = 0;  // the last tick's time (the log lines')
  double tick_ms_ = 0, memory_ms_ = 0;
  int encoded_frames_ = 0;
  NavPhase phase_ = NavPhase::plan;
  struct ScanSample {
    double yaw;
    float energy;
  };
  std::vector<ScanSample> scan_;
  double scan_turned_ = 0, scan_started_ = 0, turn_target_ = 0;
  // the arrival look-around: from the heading at the candidate to -look, then to +look
  double verify_center_ = 0, verify_started_ = 0, verify_blocked_until_ = -1;
  int verify_leg_ = 0;
  float verify_min_ = 2;
  std::optional<robot::RgbImage> verify_best_;  // the look-around's lowest-energy view (for the geometric check)
  robot::RgbImage goal_image_;                  // the goal photo as given
  int goal_features_ = 0;                       // its ORB features: too few and the geometric check is skipped
  void begin_verify(double now);
  MotionCommand verify_turn(double now, bool encoded);
  float best_energy_ = 0;         // the lowest goal energy since planning began
  double best_energy_time_ = 0;   // ... when it was reached

  // ---- the memory (issue 19; docs/design/exploration.md) ----
  std::unique_ptr<TopoMemory> memory_;
  std::shared_ptr<const MemorySnapshot> snapshot_;
  std::optional<robot::Scan> scan_latest_;
  double scan_latest_stamp_ = -1e300, scan_used_stamp_ = -1e300;
  std::vector<int> look_bins_;    // the look-around's headings still to see (bins), front first
  bool look_pending_ = false;     // ... chosen at its first step
  double look_stop_started_ = 0;
  struct Route {
    std::vector<engine::Pose2> points;  // the polyline, from where the robot was
    double progress_m = 0, length_m = 0;
    double progressed_at = 0;            // when progress last grew by 0.1 m
    double progress_mark_m = 0;
    bool to_goal = false;                // to a view of the goal (then turn and plan), else to a frontier (then look)
    int node = -1, bin = -1;
  };
  std::optional<Route> route_;
  int plan_node_ = -1, plan_bin_ = -1;  // the view the current plans started from (spent when they stall)
  std::string target_;                 // the snapshot's target
  int target_node_ = -1, target_bin_ = -1;
  /// The memory's next move after a look-around or a failed walk: to the goal's best view, a frontier, or plan here.
  void decide(double now);
  void begin_route(double now, int node, int bin, bool to_goal);
  MotionCommand follow_route(double now, bool encoded);
  MotionCommand look_stops(double now);
  void remember();                // the newest history frame (and the newest scan) into the memory
  void update_snapshot();
  void plan_from_here(double now);
};

}  // namespace relnwm::server
