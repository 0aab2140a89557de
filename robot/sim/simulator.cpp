#include "robot/sim/simulator.hpp"

#include <GL/osmesa.h>
#include <mujoco/mujoco.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <cstdio>
#include <cstring>

#include "engine/core/error.hpp"

namespace relnwm::robot::sim {

namespace {

constexpr double kPi = 3.14159265358979323846;

// The velocity servos' time constant: fast enough to track the acceleration-limited command,
// slow enough for explicit Euler at 0.01 s (dt·kv/m = 0.33 < 2).
constexpr double kServoSeconds = 0.03;
// Actuator forces are limited to this multiple of what the acceleration limits need: pushing into
// a wall then cannot drive the soft contact in by more than a few millimetres.
constexpr double kForceHeadroom = 3.0;

std::string num(double x) {
  char b[32];
  std::snprintf(b, sizeof b, "%.6g", x);
  return b;
}

double wrap_angle(double a) {
  a = std::fmod(a + kPi, 2 * kPi);
  if (a < 0) a += 2 * kPi;
  return a - kPi;
}

}  // namespace


RgbImage to_rgb_image(const Frame& frame) {
  RgbImage img;
  img.width = frame.width;
  img.height = frame.height;
  img.data.resize(frame.rgb.size());
  for (std::size_t i = 0; i < frame.rgb.size(); ++i) img.data[i] = frame.rgb[i] * (1.0f / 255.0f);
  return img;
}

std::string model_xml(const World& world, const SimConfig& cfg) {
  const auto& r = cfg.robot;
  const auto& c = cfg.camera;
  // MuJoCo's fovy is vertical: from the horizontal FOV through the aspect ratio.
  const double hfov = c.hfov_deg * kPi / 180;
  const double fovy = 2 * std::atan(std::tan(hfov / 2) * c.height_px / c.width) * 180 / kPi;
  // The camera looks along the body's +x with +z up, tilted down by the pitch: its x axis (image
  // right) is the body's -y, its y axis (image up) is (sin p, 0, cos p).
  const double p = c.pitch_deg * kPi / 180;
  const double half = r.body_height / 2 - r.radius;
  const double inertia = 0.5 * r.mass * r.radius * r.radius;
  const double force = kForceHeadroom * r.mass * r.max_linear_accel;
  const double torque = kForceHeadroom * inertia * r.max_yaw_accel;
  std::string x;
  x += "<mujoco model=\"relnwm-world-" + std::to_string(world.seed) + "\">\n";
  x += "<compiler angle=\"radian\"/>\n";
  x += "<option timestep=\"" + num(cfg.timestep) + "\" gravity=\"0 0 0\" integrator=\"Euler\"/>\n";
  // znear/zfar are fractions of the extent: 2 cm to 50 m
  x += "<statistic extent=\"10\" center=\"0 0 1\"/>\n";
  x += "<visual>\n<global offwidth=\"" + std::to_string(c.width) + "\" offheight=\"" + std::to_string(c.height_px) +
       "\"/>\n<quality offsamples=\"" + std::to_string(c.samples) + "\" shadowsize=\"0\"/>\n" +
       "<map znear=\"0.002\" zfar=\"5\"/>\n" +
       "<headlight ambient=\"0.45 0.45 0.45\" diffuse=\"0.35 0.35 0.35\" specular=\"0 0 0\"/>\n</visual>\n";
  x += "<default><geom contype=\"0\" conaffinity=\"0\"/><default class=\"solid\"><geom contype=\"2\" "
       "conaffinity=\"1\"/></default></default>\n";
  x += "<asset>\n" + world.assets_xml + "</asset>\n";
  x += "<worldbody>\n" + world.bodies_xml;
  x += "<body name=\"robot\">\n";
  x += "<joint name=\"x\" type=\"slide\" axis=\"1 0 0\"/>\n<joint name=\"y\" type=\"slide\" axis=\"0 1 0\"/>\n";
  x += "<joint name=\"yaw\" type=\"hinge\" axis=\"0 0 1\"/>\n";
  // frictionless (condim 1): the base slides along a wall it is pushed against
  x += "<geom name=\"robot\" type=\"capsule\" size=\"" + num(r.radius) + " " + num(half) + "\" pos=\"0 0 " +
       num(r.body_height / 2 + 0.02) + "\" mass=\"" + num(r.mass) +
       "\" contype=\"1\" conaffinity=\"2\" condim=\"1\" group=\"3\" rgba=\"0.2 0.2 0.2 1\"/>\n";
  x += "<camera name=\"chest\" pos=\"" + num(c.forward) + " 0 " + num(c.height) + "\" xyaxes=\"0 -1 0 " +
       num(std::sin(p)) + " 0 " + num(std::cos(p)) + "\" fovy=\"" + num(fovy) + "\"/>\n";
  x += "</body>\n</worldbody>\n<actuator>\n";
  const double kv = r.mass / kServoSeconds, kv_yaw = inertia / kServoSeconds;
  x += "<velocity joint=\"x\" kv=\"" + num(kv) + "\" forcelimited=\"true\" forcerange=\"" + num(-force) + " " +
       num(force) + "\"/>\n";
  x += "<velocity joint=\"y\" kv=\"" + num(kv) + "\" forcelimited=\"true\" forcerange=\"" + num(-force) + " " +
       num(force) + "\"/>\n";
  x += "<velocity joint=\"yaw\" kv=\"" + num(kv_yaw) + "\" forcelimited=\"true\" forcerange=\"" + num(-torque) + " " +
       num(torque) + "\"/>\n";
  x += "</actuator>\n</mujoco>\n";
  return x;
}

struct Simulator::Impl {
  SimConfig cfg;
  World world;
  mjModel* m = nullptr;
  mjData* d = nullptr;
  mjData* scratch = nullptr;  // render_at's kinematics, so the physics state stays untouched
  OSMesaContext gl = nullptr;
  std::vector<unsigned char> window;  // OSMesa's default framebuffer (unused: MuJoCo draws offscreen)
  mjrContext con{};
  mjvScene scn{};
  mjvOption opt{};
  mjvCamera cam{};
  bool gl_ready = false, scene_ready = false;
  int robot_geom = -1;
  int robot_body = -1;
  Command cmd;        // the tracked command after limits
  double pending = 0;  // simulated time requested but not yet stepped
  int collisions = 0;
  long long contact_steps = 0;
  bool touching = false;

  ~Impl() {
    // mjr_freeContext deletes GL objects: this context must be current (no throwing here)
    const bool current = gl && (OSMesaGetCurrentContext() == gl ||
                                OSMesaMakeCurrent(gl, window.data(), GL_UNSIGNED_BYTE, cfg.camera.width,
                                                  cfg.camera.height_px));
    if (gl_ready && current) mjr_freeContext(&con);
    if (scene_ready) mjv_freeScene(&scn);
    if (gl) {
      if (OSMesaGetCurrentContext() == gl) OSMesaMakeCurrent(nullptr, nullptr, 0, 0, 0);
      OSMesaDestroyContext(gl);
    }
    if (scratch) mj_deleteData(scratch);
    if (d) mj_deleteData(d);
    if (m) mj_deleteModel(m);
  }

  void make_current() {
    if (!OSMesaMakeCurrent(gl, window.data(), GL_UNSIGNED_BYTE, cfg.camera.width, cfg.camera.height_px))
      throw Error("simulator: OSMesaMakeCurrent failed");
  }

  void load(const Pose2& start) {
    const std::string xml = model_xml(world, cfg);
    // mj_loadXML reads files; a one-file virtual file system keeps it in memory (2 MB struct: heap)
    auto vfs = std::make_unique<mjVFS>();
    mj_defaultVFS(vfs.get());
    const char* name = "world.xml";
    if (mj_makeEmptyFileVFS(vfs.get(), name, static_cast<int>(xml.size())) != 0)
      throw Error("simulator: cannot create the in-memory MJCF file");
    std::memcpy(vfs->filedata[mj_findFileVFS(vfs.get(), name)], xml.data(), xml.size());
    char err[1024] = "";
    m = mj_loadXML(name, vfs.get(), err, sizeof err);
    mj_deleteVFS(vfs.get());
    if (!m) throw Error(std::string("simulator: MuJoCo rejected the generated model: ") + err);
    d = mj_makeData(m);
    scratch = mj_makeData(m);
    robot_geom = mj_name2id(m, mjOBJ_GEOM, "robot");
    robot_body = mj_name2id(m, mjOBJ_BODY, "robot");
    RELNWM_DEMAND(robot_geom >= 0 && m->nq == 3 && m->nu == 3);
    set_pose(start);

    gl = OSMesaCreateContextExt(OSMESA_RGBA, 24, 8, 0, nullptr);
    if (!gl) throw Error("simulator: cannot create an OSMesa context");
    window.assign(static_cast<std::size_t>(cfg.camera.width) * cfg.camera.height_px * 4, 0);
    make_current();
    mjr_defaultContext(&con);
    mjr_makeContext(m, &con, mjFONTSCALE_50);
    gl_ready = true;
    mjr_setBuffer(mjFB_OFFSCREEN, &con);
    if (con.currentBuffer != mjFB_OFFSCREEN || con.offWidth < cfg.camera.width || con.offHeight < cfg.camera.height_px)
      throw Error("simulator: no offscreen buffer of " + std::to_string(cfg.camera.width) + "x" +
                  std::to_string(cfg.camera.height_px));
    mjv_defaultScene(&scn);
    mjv_makeScene(m, &scn, m->ngeom + 16);
    scene_ready = true;
    // what costs time in a software rasteriser and tells nothing about the place
    scn.flags[mjRND_SHADOW] = 0;
    scn.flags[mjRND_REFLECTION] = 0;
    scn.flags[mjRND_SKYBOX] = 0;
    scn.flags[mjRND_FOG] = 0;
    scn.flags[mjRND_HAZE] = 0;
    mjv_defaultOption(&opt);
    opt.geomgroup[3] = 0;  // the robot's own collider
    mjv_defaultCamera(&cam);
    cam.type = mjCAMERA_FIXED;
    cam.fixedcamid = mj_name2id(m, mjOBJ_CAMERA, "chest");
  }

  void set_pose(const Pose2& p) {
    mj_resetData(m, d);
    d->qpos[0] = p.x;
    d->qpos[1] = p.y;
    d->qpos[2] = p.yaw;
    cmd = {};
    pending = 0;
    touching = false;
    mj_forward(m, d);
  }

  void substep(const Command& want) {
    const auto& r = cfg.robot;
    const double ts = m->opt.timestep;
    const Command target = {std::clamp(want.vx, -r.max_backward_mps, r.max_forward_mps),
                            std::clamp(want.vy, -r.max_lateral_mps, r.max_lateral_mps),
                            std::clamp(want.wz, -r.max_yaw_rate_rps, r.max_yaw_rate_rps)};
    double dvx = target.vx - cmd.vx, dvy = target.vy - cmd.vy;
    const double dv = std::hypot(dvx, dvy), dv_max = r.max_linear_accel * ts;
    if (dv > dv_max) {
      dvx *= dv_max / dv;
      dvy *= dv_max / dv;
    }
    cmd.vx += dvx;
    cmd.vy += dvy;
    cmd.wz += std::clamp(target.wz - cmd.wz, -r.max_yaw_accel * ts, r.max_yaw_accel * ts);
    const double c = std::cos(d->qpos[2]), s = std::sin(d->qpos[2]);
    d->ctrl[0] = c * cmd.vx - s * cmd.vy;
    d->ctrl[1] = s * cmd.vx + c * cmd.vy;
    d->ctrl[2] = cmd.wz;
    mj_step(m, d);
    bool now = false;
    for (int i = 0; i < d->ncon; ++i)
      if (d->contact[i].geom1 == robot_geom || d->contact[i].geom2 == robot_geom) now = true;
    if (now && !touching) ++collisions;
    if (now) ++contact_steps;
    touching = now;
  }

  Frame draw(mjData* data) {
    if (OSMesaGetCurrentContext() != gl) make_current();
    // rendering needs only positions: kinematics and camera poses, not the full mj_forward
    mj_kinematics(m, data);
    mj_camlight(m, data);
    mjv_updateScene(m, data, &opt, nullptr, &cam, mjCAT_ALL, &scn);
    const int w = cfg.camera.width, h = cfg.camera.height_px;
    const mjrRect viewport = {0, 0, w, h};
    mjr_render(viewport, &scn, &con);
    Frame f;
    f.width = w;
    f.height = h;
    f.rgb.resize(static_cast<std::size_t>(w) * h * 3);
    std::vector<unsigned char> flipped(f.rgb.size());
    mjr_readPixels(flipped.data(), nullptr, viewport, &con);
    const std::size_t row = static_cast<std::size_t>(w) * 3;
    for (int y = 0; y < h; ++y)  // OpenGL's rows run bottom-up
      std::memcpy(&f.rgb[y * row], &flipped[(h - 1 - y) * row], row);
    return f;
  }
};

Simulator::Simulator(const SimConfig& config, std::uint64_t seed) : impl_(std::make_unique<Impl>()) {
  config.validate();
  impl_->cfg = config;
  impl_->world = generate_world(config.world, seed);
  engine::Rng rng(seed, engine::Rng::stream_of("start"));
  impl_->load(impl_->world.grid.sample_free_pose(rng, config.start_clearance));
}

Simulator::Simulator(const SimConfig& config, World world, const Pose2& start) : impl_(std::make_unique<Impl>()) {
  config.validate();
  impl_->cfg = config;
  impl_->world = std::move(world);
  impl_->load(start);
}

Simulator::~Simulator() = default;

void Simulator::step(double dt_seconds, const Command& command) {
  if (!(dt_seconds >= 0)) throw Error("simulator: step of " + std::to_string(dt_seconds) + " s");
  const double ts = impl_->m->opt.timestep;
  impl_->pending += dt_seconds;
  const auto n = static_cast<long long>(std::floor(impl_->pending / ts + 1e-6));
  impl_->pending -= static_cast<double>(n) * ts;
  for (long long i = 0; i < n; ++i) impl_->substep(command);
}

void Simulator::reset(const Pose2& pose) { impl_->set_pose(pose); }

Pose2 Simulator::pose() const {
  const auto* q = impl_->d->qpos;
  return {q[0], q[1], wrap_angle(q[2])};
}

Command Simulator::commanded() const { return impl_->cmd; }

Command Simulator::velocity() const {
  const auto* q = impl_->d->qpos;
  const auto* v = impl_->d->qvel;
  const double c = std::cos(q[2]), s = std::sin(q[2]);
  return {c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]};
}

double Simulator::time() const { return impl_->d->time; }
robot::Scan Simulator::scan() const {
  const auto& c = impl_->cfg.scan;
  const mjModel* m = impl_->m;
  const mjData* d = impl_->d;
  robot::Scan s;
  s.stamp = d->time;
  s.angle_min = -M_PI;
  s.angle_step = 2 * M_PI / c.beams;
  s.range_max = c.range_max;
  s.ranges.assign(static_cast<std::size_t>(c.beams), std::numeric_limits<float>::infinity());
  const mjtByte groups[mjNGROUP] = {1, 1, 1, 0, 0, 0};  // not group 3: the robot's own collider
  const double x = d->qpos[0], y = d->qpos[1], yaw = d->qpos[2];
  for (int i = 0; i < c.beams; ++i) {
    const double a = yaw + s.angle_min + i * s.angle_step;
    const mjtNum dir[3] = {std::cos(a), std::sin(a), 0};
    for (double h : c.heights) {
      const mjtNum from[3] = {x, y, h};
      int geom = -1;
      const mjtNum r = mj_ray(m, d, from, dir, groups, 1, impl_->robot_body, &geom);
      if (r >= 0 && r <= c.range_max) s.ranges[i] = std::min(s.ranges[i], static_cast<float>(r));
    }
  }
  return s;
}

int Simulator::collisions() const { return impl_->collisions; }
double Simulator::contact_seconds() const { return impl_->contact_steps * impl_->m->opt.timestep; }
bool Simulator::in_contact() const { return impl_->touching; }

Frame Simulator::render() { return impl_->draw(impl_->d); }

Frame Simulator::render_at(const Pose2& pose) {
  mjData* s = impl_->scratch;
  s->qpos[0] = pose.x;
  s->qpos[1] = pose.y;
  s->qpos[2] = pose.yaw;
  return impl_->draw(s);
}

const World& Simulator::world() const { return impl_->world; }
const SimConfig& Simulator::config() const { return impl_->cfg; }

}  // namespace relnwm::robot::sim
