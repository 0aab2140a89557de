// Cyclone DDS 0.10's C API in RAII, the little the robot link needs: one domain per process with
// the project's XML configuration, participants, typed writers (that wait for a matched reader
// before their first write: VOLATILE drops earlier samples) and subscriptions that call back on a
// thread of their own. Types are the idlc-generated C structs of robot/dds/idl (dds-interop.md).
//
//   dds::Participant p({.domain_id = 0, .config_xml = read_file("config/cyclonedds-loopback.xml")});
//   dds::Writer<geometry_msgs_msg_dds__PointStamped_> w(p, geometry_msgs_msg_dds__PointStamped__desc,
//                                                       "rt/way_point", {.reliable = true, .depth = 5});
//   w.write(sample);
//   dds::Subscription<nav_msgs_msg_dds__Odometry_> s(p, desc, "rt/odom", {}, [](const auto& m) {...});
#pragma once

#include <dds/dds.h>

#include <atomic>
#include <chrono>
#include <functional>
#include <memory>
#include <string>
#include <thread>

#include "engine/core/error.hpp"

namespace relnwm::robot::dds {

struct DomainConfig {
  int domain_id = 0;
  /// Cyclone XML (the content, not a path); empty: Cyclone's own lookup (CYCLONEDDS_URI, else defaults).
  std::string config_xml;
};

/// The XML of a Cyclone configuration file, checked to be one (relnwm::Error naming the file).
std::string read_cyclone_config(const std::string& path);

/// Throws relnwm::Error("<what>: <Cyclone's reason>") when `rc` is a Cyclone error code.
dds_return_t check(dds_return_t rc, const std::string& what);

struct Qos {
  bool reliable = true;
  int depth = 1;       // KEEP_LAST depth
  bool transient_local = false;
};

/// A participant in its domain. The domain is created once per process and id (Cyclone allows no
/// second one, dds-interop.md §7.6); a later participant asking for another configuration of the
/// same id is refused.
class Participant {
 public:
  explicit Participant(const DomainConfig& config);
  ~Participant();
  Participant(const Participant&) = delete;
  Participant& operator=(const Participant&) = delete;
  dds_entity_t handle() const { return pp_; }
  /// A topic of this participant (Cyclone hands out the same topic for the same name and type).
  dds_entity_t topic(const dds_topic_descriptor_t& desc, const std::string& name);

 private:
  dds_entity_t pp_ = 0;
  int domain_id_ = 0;
};

namespace detail {
dds_qos_t* make_qos(const Qos& q);
dds_entity_t make_writer(Participant& p, const dds_topic_descriptor_t& desc, const std::string& topic, const Qos& q);
dds_entity_t make_reader(Participant& p, const dds_topic_descriptor_t& desc, const std::string& topic, const Qos& q);
int matched_readers(dds_entity_t writer);
int matched_writers(dds_entity_t reader);
}  // namespace detail

class WriterBase {
 public:
  WriterBase(Participant& p, const dds_topic_descriptor_t& desc, std::string topic, const Qos& qos);
  ~WriterBase();
  WriterBase(const WriterBase&) = delete;
  WriterBase& operator=(const WriterBase&) = delete;
  int matched() const { return detail::matched_readers(wr_); }
  /// Polls until at least one reader is matched; false on timeout.
  bool wait_matched(std::chrono::duration<double> timeout) const;
  const std::string& topic() const { return topic_; }

 protected:
  void write_raw(const void* sample);
  dds_entity_t wr_ = 0;
  std::string topic_;
};

/// A writer of T (an idlc C struct).
template <class T>
class Writer : public WriterBase {
 public:
  using WriterBase::WriterBase;
  /// Throws relnwm::Error naming the topic when Cyclone refuses the sample.
  void write(const T& sample) { write_raw(&sample); }
};

/// A reader whose samples are handed to a callback on the subscription's own thread (never on
/// Cyclone's receive thread, so a slow handler delays only itself). The callback's exceptions are
/// logged and the sample dropped: a bad sample never ends the subscription.
class SubscriptionBase {
 public:
  using Handler = std::function<void(const void* sample)>;
  SubscriptionBase(Participant& p, const dds_topic_descriptor_t& desc, std::string topic, const Qos& qos,
                   Handler handler);
  ~SubscriptionBase();
  SubscriptionBase(const SubscriptionBase&) = delete;
  SubscriptionBase& operator=(const SubscriptionBase&) = delete;
  int matched() const { return detail::matched_writers(rd_); }
  const std::string& topic() const { return topic_; }

 private:
  void loop();
  dds_entity_t rd_ = 0, ws_ = 0, cond_ = 0, guard_ = 0;
  std::string topic_;
  Handler handler_;
  std::atomic<bool> running_{true};
  long long dropped_ = 0;  // samples whose handler threw (the subscription's thread only)
  std::thread thread_;
};

template <class T>
class Subscription : public SubscriptionBase {
 public:
  Subscription(Participant& p, const dds_topic_descriptor_t& desc, std::string topic, const Qos& qos,
               std::function<void(const T&)> on_sample)
      : SubscriptionBase(p, desc, std::move(topic), qos,
                         [f = std::move(on_sample)](const void* s) { f(*static_cast<const T*>(s)); }) {}
};

/// Nanoseconds on CLOCK_MONOTONIC: unitree_sdk2's request ids and the stamps of our own topics'
/// monotonic fields.
std::int64_t monotonic_ns();

}  // namespace relnwm::robot::dds
