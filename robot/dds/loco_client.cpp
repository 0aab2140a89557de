#include "robot/dds/loco_client.hpp"

#include <cmath>
#include <nlohmann/json.hpp>
#include <sstream>

#include "engine/core/log.hpp"

namespace relnwm::robot::dds {

using Clock = std::chrono::steady_clock;

namespace {
std::string seconds_text(double s) {
  std::ostringstream o;
  o << s;
  return o.str();
}
}  // namespace

std::string rpc_code_message(int code) {
  switch (code) {
    case 0: return "ok";
    case 3001: return "unknown error";
    case 3102: return "send error: no loco server matched (wrong service name or interface? G1 firmware >= 1.4.0 answers on \"sport\")";
    case 3103: return "API not registered";
    case 3104: return "timeout: no reply";
    case 3105: return "reply does not match the request";
    case 3106: return "invalid response data";
    case 3107: return "invalid lease";
    case 3202: return "server internal error";
    case 3203: return "API not implemented";
    case 3204: return "bad parameter";
    case 3205: return "request rejected";
    case 3206: return "lease invalid";
    case 3207: return "lease exists";
    case 7301: return "LocoState not available (is the high-level motion service running?)";
    case 7302: return "invalid fsm id";
    case 7303: return "invalid task id";
    default: return "code " + std::to_string(code);
  }
}

std::string loco_api_name(std::int64_t api_id) {
  switch (api_id) {
    case loco_api::get_fsm_id: return "GetFsmId";
    case loco_api::get_fsm_mode: return "GetFsmMode";
    case loco_api::set_fsm_id: return "SetFsmId";
    case loco_api::set_velocity: return "SetVelocity";
    default: return "api " + std::to_string(api_id);
  }
}

LocoClient::LocoClient(Participant& participant, LocoConfig config)
    : config_((config.validate(), std::move(config))),
      requests_(participant, unitree_api_msg_dds__Request__desc, "rt/api/" + config_.service + "/request",
                {.reliable = true, .depth = 10}) {
  responses_ = std::make_unique<Subscription<unitree_api_msg_dds__Response_>>(
      participant, unitree_api_msg_dds__Response__desc, "rt/api/" + config_.service + "/response",
      // reliable, as unitree_ros2's client (so the robot's response writer is reliable, dds-interop.md
      // §1.5): a best-effort reader lost replies here when a large camera sample filled the socket
      Qos{.reliable = true, .depth = 10}, [this](const unitree_api_msg_dds__Response_& r) { on_response(r); });
  sweeper_ = std::thread([this] { expire(); });
}

LocoClient::~LocoClient() {
  {
    std::lock_guard lock(mu_);
    running_.store(false);
  }
  sweep_cv_.notify_all();
  sweeper_.join();
  responses_.reset();
  std::lock_guard lock(mu_);
  for (auto& [id, p] : pending_)
    p.reply.set_exception(std::make_exception_ptr(Error("loco " + loco_api_name(p.api_id) + ": client closed")));
}

bool LocoClient::connected() const { return requests_.matched() > 0 && responses_->matched() > 0; }

bool LocoClient::wait_connected(std::chrono::duration<double> timeout) const {
  const auto deadline = Clock::now() + timeout;
  while (!connected()) {
    if (Clock::now() >= deadline) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return true;
}

std::future<LocoReply> LocoClient::call_async(std::int64_t api_id, const std::string& parameter) {
  const std::string what = "loco " + loco_api_name(api_id) + " on rt/api/" + config_.service + "/request";
  if (requests_.matched() == 0) throw Error(what + ": " + rpc_code_message(3102) + " (3102)");
  std::future<LocoReply> f;
  std::int64_t id;
  {
    std::lock_guard lock(mu_);
    id = std::max(last_id_ + 1, monotonic_ns());  // unique even for two calls in one nanosecond
    last_id_ = id;
    auto& p = pending_[id];
    p.api_id = api_id;
    p.sent = Clock::now();
    p.deadline = p.sent + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(config_.timeout_s));
    f = p.reply.get_future();
  }
  unitree_api_msg_dds__Request_ req{};
  req.header.identity.id = id;
  req.header.identity.api_id = api_id;
  req.header.lease.id = 0;
  req.header.policy.priority = 0;
  req.header.policy.noreply = false;
  req.parameter = const_cast<char*>(parameter.c_str());
  req.binary = {0, 0, nullptr, false};
  try {
    requests_.write(req);
  } catch (const Error& e) {
    std::lock_guard lock(mu_);
    pending_.erase(id);
    throw Error(what + ": " + e.what());
  }
  sweep_cv_.notify_all();
  return f;
}

LocoReply LocoClient::call(std::int64_t api_id, const std::string& parameter) {
  LocoReply r = call_async(api_id, parameter).get();
  if (r.code != 0)
    throw Error("loco " + loco_api_name(api_id) + ": " + rpc_code_message(r.code) + " (" + std::to_string(r.code) + ")");
  return r;
}

LocoClient::Outcome LocoClient::outcome() const {
  std::lock_guard lock(mu_);
  return outcome_;
}

void LocoClient::failed(const std::string& message, Clock::time_point sent) {
  if (sent >= outcome_.failure_sent) {
    outcome_.failure = message;
    outcome_.failure_sent = sent;
  }
  log::Line(log::Level::warn, "loco_call_failed").kv("error", message);
}

void LocoClient::on_response(const unitree_api_msg_dds__Response_& r) {
  std::lock_guard lock(mu_);
  auto it = pending_.find(r.header.identity.id);
  if (it == pending_.end()) return;  // another client's, or one we gave up on
  const std::string api = "loco " + loco_api_name(it->second.api_id);
  if (r.header.identity.api_id != it->second.api_id) {
    const std::string m = api + ": the reply is for api " + std::to_string(r.header.identity.api_id) + " (3105)";
    failed(m, it->second.sent);
    it->second.reply.set_exception(std::make_exception_ptr(Error(m)));
  } else {
    const int code = r.header.status.code;
    if (code == 0) {
      outcome_.success_sent = std::max(outcome_.success_sent, it->second.sent);
      log::Line(log::Level::debug, "loco_reply").kv("api", it->second.api_id).kv("id", r.header.identity.id);
    }
    else
      failed(api + ": " + rpc_code_message(code) + " (" + std::to_string(code) + ")", it->second.sent);
    it->second.reply.set_value({code, r.data ? std::string(r.data) : std::string()});
  }
  pending_.erase(it);
}

void LocoClient::expire() {
  std::unique_lock lock(mu_);
  while (running_.load()) {
    const auto now = Clock::now();
    auto next = now + std::chrono::seconds(1);
    for (auto it = pending_.begin(); it != pending_.end();) {
      if (it->second.deadline <= now) {
        const std::string m = "loco " + loco_api_name(it->second.api_id) + ": no reply on rt/api/" + config_.service +
                              "/response in " + seconds_text(config_.timeout_s) + " s (3104)";
        failed(m, it->second.sent);
        it->second.reply.set_exception(std::make_exception_ptr(Error(m)));
        it = pending_.erase(it);
      } else {
        next = std::min(next, it->second.deadline);
        ++it;
      }
    }
    sweep_cv_.wait_until(lock, next);
  }
}

void LocoClient::set_fsm_id(int id) { call(loco_api::set_fsm_id, nlohmann::json{{"data", id}}.dump()); }

int LocoClient::fsm_id() {
  const LocoReply r = call(loco_api::get_fsm_id, "");
  try {
    return nlohmann::json::parse(r.data).at("data").get<int>();
  } catch (const std::exception&) {
    throw Error("loco GetFsmId: unreadable reply '" + r.data.substr(0, 80) + "' (3106)");
  }
}

std::string LocoClient::velocity_parameter(double vx, double vy, double omega, double duration_s) {
  return nlohmann::json{{"velocity", {vx, vy, omega}}, {"duration", duration_s}}.dump();
}

void LocoClient::set_velocity(double vx, double vy, double omega, double duration_s) {
  call(loco_api::set_velocity, velocity_parameter(vx, vy, omega, duration_s));
}

}  // namespace relnwm::robot::dds
