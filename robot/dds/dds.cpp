#include "robot/dds/dds.hpp"

#include <fstream>
#include <map>
#include <mutex>
#include <sstream>
#include <thread>

#include "engine/core/log.hpp"

namespace relnwm::robot::dds {

dds_return_t check(dds_return_t rc, const std::string& what) {
  if (rc < 0) throw Error(what + ": " + dds_strretcode(rc));
  return rc;
}

std::string read_cyclone_config(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw Error(path + ": cannot read the Cyclone DDS configuration");
  std::ostringstream s;
  s << f.rdbuf();
  std::string xml = s.str();
  if (xml.find("<CycloneDDS") == std::string::npos)
    throw Error(path + ": not a Cyclone DDS configuration (no <CycloneDDS> element)");
  return xml;
}

namespace {

struct DomainEntry {
  dds_entity_t domain = 0;
  std::string config;
  int users = 0;
};
std::mutex domains_mu;
std::map<int, DomainEntry> domains;

}  // namespace

Participant::Participant(const DomainConfig& config) : domain_id_(config.domain_id) {
  if (config.domain_id < 0 || config.domain_id > 232)
    throw Error("dds: domain id " + std::to_string(config.domain_id) + " is outside 0..232");
  std::lock_guard lock(domains_mu);
  auto& d = domains[config.domain_id];
  if (d.users == 0) {
    if (!config.config_xml.empty()) {
      const dds_entity_t dom = dds_create_domain(config.domain_id, config.config_xml.c_str());
      if (dom < 0) {
        domains.erase(config.domain_id);
        throw Error("dds: cannot create domain " + std::to_string(config.domain_id) + " with the given configuration: " +
                    dds_strretcode(dom) + " (Cyclone logs the reason; a wrong interface name is the usual one)");
      }
      d.domain = dom;
    }
    d.config = config.config_xml;
  } else if (d.config != config.config_xml) {
    throw Error("dds: domain " + std::to_string(config.domain_id) +
                " already exists in this process with another configuration (Cyclone allows one per process)");
  }
  pp_ = dds_create_participant(static_cast<dds_domainid_t>(config.domain_id), nullptr, nullptr);
  if (pp_ < 0) {
    if (d.users == 0) {
      if (d.domain > 0) dds_delete(d.domain);
      domains.erase(config.domain_id);
    }
    throw Error("dds: cannot create a participant in domain " + std::to_string(config.domain_id) + ": " +
                dds_strretcode(pp_));
  }
  ++d.users;
}

Participant::~Participant() {
  dds_delete(pp_);
  std::lock_guard lock(domains_mu);
  auto it = domains.find(domain_id_);
  if (it != domains.end() && --it->second.users == 0) {
    if (it->second.domain > 0) dds_delete(it->second.domain);
    domains.erase(it);
  }
}

dds_entity_t Participant::topic(const dds_topic_descriptor_t& desc, const std::string& name) {
  return check(dds_create_topic(pp_, &desc, name.c_str(), nullptr, nullptr), "dds: topic " + name);
}

namespace detail {

dds_qos_t* make_qos(const Qos& q) {
  dds_qos_t* qos = dds_create_qos();
  // rmw_cyclonedds: RELIABLE with infinite blocking, BEST_EFFORT with 0 (dds-interop.md §3.4); our
  // writers block at most 100 ms (Cyclone's default) so that a stuck peer cannot hold a control loop.
  if (q.reliable)
    dds_qset_reliability(qos, DDS_RELIABILITY_RELIABLE, DDS_MSECS(100));
  else
    dds_qset_reliability(qos, DDS_RELIABILITY_BEST_EFFORT, 0);
  dds_qset_history(qos, DDS_HISTORY_KEEP_LAST, q.depth);
  dds_qset_durability(qos, q.transient_local ? DDS_DURABILITY_TRANSIENT_LOCAL : DDS_DURABILITY_VOLATILE);
  return qos;
}

dds_entity_t make_writer(Participant& p, const dds_topic_descriptor_t& desc, const std::string& topic, const Qos& q) {
  dds_qos_t* qos = make_qos(q);
  const dds_entity_t w = dds_create_writer(p.handle(), p.topic(desc, topic), qos, nullptr);
  dds_delete_qos(qos);
  return check(w, "dds: writer on " + topic);
}

dds_entity_t make_reader(Participant& p, const dds_topic_descriptor_t& desc, const std::string& topic, const Qos& q) {
  dds_qos_t* qos = make_qos(q);
  const dds_entity_t r = dds_create_reader(p.handle(), p.topic(desc, topic), qos, nullptr);
  dds_delete_qos(qos);
  return check(r, "dds: reader on " + topic);
}

int matched_readers(dds_entity_t writer) {
  dds_publication_matched_status_t st{};
  if (dds_get_publication_matched_status(writer, &st) < 0) return 0;
  return static_cast<int>(st.current_count);
}

int matched_writers(dds_entity_t reader) {
  dds_subscription_matched_status_t st{};
  if (dds_get_subscription_matched_status(reader, &st) < 0) return 0;
  return static_cast<int>(st.current_count);
}

}  // namespace detail

WriterBase::WriterBase(Participant& p, const dds_topic_descriptor_t& desc, std::string topic, const Qos& qos)
    : topic_(std::move(topic)) {
  wr_ = detail::make_writer(p, desc, topic_, qos);
}

WriterBase::~WriterBase() { dds_delete(wr_); }

bool WriterBase::wait_matched(std::chrono::duration<double> timeout) const {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (matched() == 0) {
    if (std::chrono::steady_clock::now() >= deadline) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return true;
}

void WriterBase::write_raw(const void* sample) { check(dds_write(wr_, sample), "dds: write on " + topic_); }

SubscriptionBase::SubscriptionBase(Participant& p, const dds_topic_descriptor_t& desc, std::string topic,
                                   const Qos& qos, Handler handler)
    : topic_(std::move(topic)), handler_(std::move(handler)) {
  rd_ = detail::make_reader(p, desc, topic_, qos);
  try {
    ws_ = check(dds_create_waitset(p.handle()), "dds: waitset for " + topic_);
    cond_ = check(dds_create_readcondition(rd_, DDS_ANY_STATE), "dds: read condition for " + topic_);
    guard_ = check(dds_create_guardcondition(p.handle()), "dds: guard condition for " + topic_);
    check(dds_waitset_attach(ws_, cond_, 1), "dds: waitset attach");
    check(dds_waitset_attach(ws_, guard_, 0), "dds: waitset attach");
  } catch (...) {
    for (dds_entity_t e : {guard_, cond_, ws_, rd_})
      if (e > 0) dds_delete(e);
    throw;
  }
  thread_ = std::thread([this] { loop(); });
}

SubscriptionBase::~SubscriptionBase() {
  running_.store(false);
  dds_set_guardcondition(guard_, true);
  if (thread_.joinable()) thread_.join();
  for (dds_entity_t e : {guard_, cond_, ws_, rd_}) dds_delete(e);
}

void SubscriptionBase::loop() {
  constexpr int batch = 16;
  while (running_.load()) {
    if (dds_waitset_wait(ws_, nullptr, 0, DDS_MSECS(200)) < 0) {  // never a busy loop
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
      continue;
    }
    for (;;) {
      void* samples[batch] = {nullptr};
      dds_sample_info_t infos[batch];
      const dds_return_t n = dds_take(cond_, samples, infos, batch, batch);
      if (n <= 0) break;
      for (int i = 0; i < n; ++i) {
        if (!infos[i].valid_data) continue;
        std::string error;
        try {
          handler_(samples[i]);
        } catch (const std::exception& e) {
          error = e.what();
        } catch (...) {
          error = "unknown exception";
        }
        if (error.empty()) continue;
        ++dropped_;
        if ((dropped_ & (dropped_ - 1)) == 0)  // the 1st, 2nd, 4th, 8th...: no flood at 500 Hz
          log::Line(log::Level::warn, "dds_sample_dropped").kv("topic", topic_).kv("dropped", dropped_).kv("error", error);
      }
      dds_return_loan(cond_, samples, n);
      if (n < batch) break;
    }
  }
}

std::int64_t monotonic_ns() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<std::int64_t>(ts.tv_sec) * 1000000000LL + ts.tv_nsec;
}

}  // namespace relnwm::robot::dds
