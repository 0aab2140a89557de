// relnwm-dds-probe: a DDS reader for the tests, in a process of its own and built from the IDL
// with nothing but Cyclone's C API (none of robot/dds), so that what it reports is what any other
// DDS program - unitree_sdk2 on the robot, a ROS 2 node - would receive. It prints one JSON line per
// sample on stdout (with the raw XCDR bytes for loco requests) and "ready" once it is subscribed.
//
//   relnwm-dds-probe --domain 41 --config FILE.xml --type request|point|path --topic T [--seconds S]
#include <dds/dds.h>
#include <dds/ddsi/ddsi_serdata.h>

#include <chrono>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>

#include "geometry_msgs.h"
#include "nav_msgs.h"
#include "unitree_api.h"

namespace {

std::string hex(const unsigned char* p, std::size_t n) {
  static const char* d = "0123456789abcdef";
  std::string s;
  for (std::size_t i = 0; i < n; ++i) s += {d[p[i] >> 4], d[p[i] & 15]};
  return s;
}

double now_s() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

nlohmann::json header(const std_msgs_msg_dds__Header_& h) {
  return {{"sec", h.stamp.sec}, {"nanosec", h.stamp.nanosec}, {"frame_id", h.frame_id ? h.frame_id : ""}};
}

}  // namespace

int main(int argc, char** argv) {
  int domain = 0;
  double seconds = 30;
  std::string config, type, topic;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string k = argv[i], v = argv[i + 1];
    if (k == "--domain") domain = std::stoi(v);
    else if (k == "--config") config = v;
    else if (k == "--type") type = v;
    else if (k == "--topic") topic = v;
    else if (k == "--seconds") seconds = std::stod(v);
  }
  const dds_topic_descriptor_t* desc = type == "request" ? &unitree_api_msg_dds__Request__desc
                                       : type == "point" ? &geometry_msgs_msg_dds__PointStamped__desc
                                       : type == "path"  ? &nav_msgs_msg_dds__Path__desc
                                                         : nullptr;
  if (!desc || topic.empty()) {
    std::fprintf(stderr, "usage: relnwm-dds-probe --domain D --config FILE --type request|point|path --topic T\n");
    return 2;
  }
  if (!config.empty()) {
    std::ifstream f(config);
    std::stringstream s;
    s << f.rdbuf();
    if (dds_create_domain(domain, s.str().c_str()) < 0) return 3;
  }
  const dds_entity_t pp = dds_create_participant(domain, nullptr, nullptr);
  const dds_entity_t tp = dds_create_topic(pp, desc, topic.c_str(), nullptr, nullptr);
  dds_qos_t* q = dds_create_qos();  // as a ROS 2 subscription: reliable, keep-last 10
  dds_qset_reliability(q, DDS_RELIABILITY_RELIABLE, DDS_INFINITY);
  dds_qset_history(q, DDS_HISTORY_KEEP_LAST, 10);
  const dds_entity_t rd = dds_create_reader(pp, tp, q, nullptr);
  dds_delete_qos(q);
  if (pp < 0 || tp < 0 || rd < 0) return 4;
  const dds_entity_t ws = dds_create_waitset(pp);
  const dds_entity_t rc = dds_create_readcondition(rd, DDS_ANY_STATE);
  dds_waitset_attach(ws, rc, 0);
  std::printf("ready\n");
  std::fflush(stdout);
  const double end = now_s() + seconds;
  while (now_s() < end) {
    dds_waitset_wait(ws, nullptr, 0, DDS_MSECS(100));
    for (;;) {
      nlohmann::json j;
      if (type == "request") {  // the serialized form as it travelled, then the fields
        ddsi_serdata* sd = nullptr;
        dds_sample_info_t si;
        if (dds_takecdr(rd, &sd, 1, &si, DDS_ANY_STATE) <= 0) break;
        std::string bytes(ddsi_serdata_size(sd), '\0');
        ddsi_serdata_to_ser(sd, 0, bytes.size(), bytes.data());
        unitree_api_msg_dds__Request_ r{};
        const bool ok = ddsi_serdata_to_sample(sd, &r, nullptr, nullptr);
        ddsi_serdata_unref(sd);
        if (!si.valid_data || !ok) continue;
        j = {{"t", now_s()},
             {"cdr", hex(reinterpret_cast<const unsigned char*>(bytes.data()), bytes.size())},
             {"id", r.header.identity.id},
             {"api_id", r.header.identity.api_id},
             {"lease", r.header.lease.id},
             {"priority", r.header.policy.priority},
             {"noreply", r.header.policy.noreply},
             {"parameter", r.parameter ? r.parameter : ""},
             {"binary", r.binary._length}};
        unitree_api_msg_dds__Request__free(&r, DDS_FREE_CONTENTS);
      } else {
        void* buf[1] = {nullptr};
        dds_sample_info_t si;
        const int n = dds_take(rd, buf, &si, 1, 1);
        if (n <= 0) break;
        if (si.valid_data && type == "point") {
          const auto* m = static_cast<const geometry_msgs_msg_dds__PointStamped_*>(buf[0]);
          j = {{"t", now_s()}, {"header", header(m->header)}, {"x", m->point.x}, {"y", m->point.y}, {"z", m->point.z}};
        } else if (si.valid_data) {
          const auto* m = static_cast<const nav_msgs_msg_dds__Path_*>(buf[0]);
          nlohmann::json poses = nlohmann::json::array();
          for (std::uint32_t i = 0; i < m->poses._length; ++i) {
            const auto& p = m->poses._buffer[i].pose;
            poses.push_back({p.position.x, p.position.y, p.orientation.z, p.orientation.w});
          }
          j = {{"t", now_s()}, {"header", header(m->header)}, {"poses", poses}};
        }
        dds_return_loan(rd, buf, n);
        if (!si.valid_data) continue;
      }
      std::printf("%s\n", j.dump().c_str());
      std::fflush(stdout);
    }
  }
  dds_delete(pp);
  return 0;
}
