#include "daemon/dds_bus.h"

#include <arpa/inet.h>

#include <memory>
#include <sstream>

namespace cfrp::daemon {
namespace {

bool is_ipv4(const std::string& s) {
  in_addr a{};
  return inet_pton(AF_INET, s.c_str(), &a) == 1;
}

// XML text content must not carry markup.
bool is_plain(const std::string& s) {
  for (char c : s) {
    if (c == '<' || c == '>' || c == '&' || c == '"' || c == '\'' ||
        static_cast<unsigned char>(c) < 0x20)
      return false;
  }
  return true;
}

dds_qos_t* make_qos(QosProfile profile) {
  dds_qos_t* q = dds_create_qos();
  switch (profile) {
    case QosProfile::kStatus:
      dds_qset_reliability(q, DDS_RELIABILITY_RELIABLE, DDS_MSECS(100));
      dds_qset_history(q, DDS_HISTORY_KEEP_LAST, 1);
      dds_qset_durability(q, DDS_DURABILITY_VOLATILE);
      break;
    case QosProfile::kLatched:
      dds_qset_reliability(q, DDS_RELIABILITY_RELIABLE, DDS_MSECS(100));
      dds_qset_history(q, DDS_HISTORY_KEEP_LAST, 1);
      dds_qset_durability(q, DDS_DURABILITY_TRANSIENT_LOCAL);
      break;
    case QosProfile::kStream:
      dds_qset_reliability(q, DDS_RELIABILITY_RELIABLE, DDS_MSECS(100));
      dds_qset_history(q, DDS_HISTORY_KEEP_LAST, 16);
      dds_qset_durability(q, DDS_DURABILITY_VOLATILE);
      break;
    case QosProfile::kCommands:
      dds_qset_reliability(q, DDS_RELIABILITY_RELIABLE, DDS_MSECS(100));
      dds_qset_history(q, DDS_HISTORY_KEEP_ALL, 0);
      dds_qset_durability(q, DDS_DURABILITY_VOLATILE);
      break;
    case QosProfile::kBestEffort:
      dds_qset_reliability(q, DDS_RELIABILITY_BEST_EFFORT, 0);
      dds_qset_history(q, DDS_HISTORY_KEEP_LAST, 1);
      dds_qset_durability(q, DDS_DURABILITY_VOLATILE);
      break;
  }
  return q;
}

struct QosDeleter {
  void operator()(dds_qos_t* q) const { dds_delete_qos(q); }
};

}  // namespace

std::vector<std::string> DdsConfig::validate() const {
  std::vector<std::string> problems;
  if (domain_id > 230) problems.push_back("dds.domain_id must be in 0..230 (the RTPS port mapping)");
  if (partition.empty() || !is_plain(partition))
    problems.push_back("dds.partition must be a non-empty plain name");
  if (!interface_address.empty() && !is_ipv4(interface_address))
    problems.push_back("dds.interface_address '" + interface_address +
                       "' is not an IPv4 address (empty = automatic)");
  for (const auto& p : peers) {
    if (!is_ipv4(p)) problems.push_back("dds.peers: '" + p + "' is not an IPv4 address");
  }
  if (!multicast && peers.empty())
    problems.push_back("dds.multicast = false needs at least one unicast peer in dds.peers");
  if (!is_plain(discovery_tag)) problems.push_back("dds.discovery_tag must be plain text");
  if (max_message_size_bytes < 1400 || max_message_size_bytes > 65000)
    problems.push_back("dds.max_message_size_bytes must be in 1400..65000");
  return problems;
}

std::string cyclone_xml(const DdsConfig& c) {
  std::ostringstream x;
  x << "<CycloneDDS><Domain Id=\"any\"><General>";
  if (!c.interface_address.empty()) {
    x << "<Interfaces><NetworkInterface address=\"" << c.interface_address
      << "\" multicast=\"" << (c.multicast ? "true" : "false") << "\"/></Interfaces>";
  }
  x << "<AllowMulticast>" << (c.multicast ? "default" : "false") << "</AllowMulticast>";
  x << "<MaxMessageSize>" << c.max_message_size_bytes << "B</MaxMessageSize>";
  x << "</General><Discovery>";
  if (!c.multicast || !c.peers.empty()) {
    x << "<ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>100"
         "</MaxAutoParticipantIndex><Peers>";
    for (const auto& p : c.peers) x << "<Peer Address=\"" << p << "\"/>";
    x << "</Peers>";
  }
  if (!c.discovery_tag.empty()) x << "<Tag>" << c.discovery_tag << "</Tag>";
  x << "</Discovery><Internal><SocketReceiveBufferSize min=\"" << c.socket_receive_buffer_bytes
    << "B\"/></Internal></Domain></CycloneDDS>";
  return x.str();
}

dds_return_t dds_check(dds_return_t rc, const char* what) {
  if (rc < 0) throw DdsError(std::string(what) + ": " + dds_strretcode(rc));
  return rc;
}

DdsDomain::DdsDomain(const DdsConfig& config) {
  const auto problems = config.validate();
  if (!problems.empty()) {
    std::string msg = "invalid DDS configuration:";
    for (const auto& p : problems) msg += "\n  " + p;
    throw DdsError(msg);
  }
  const std::string xml = cyclone_xml(config);
  domain_ = dds_check(dds_create_domain(config.domain_id, xml.c_str()), "dds_create_domain");
  try {
    participant_ = dds_check(dds_create_participant(config.domain_id, nullptr, nullptr),
                             "dds_create_participant");
    std::unique_ptr<dds_qos_t, QosDeleter> q(dds_create_qos());
    dds_qset_partition1(q.get(), config.partition.c_str());
    publisher_ = dds_check(dds_create_publisher(participant_, q.get(), nullptr),
                           "dds_create_publisher");
    subscriber_ = dds_check(dds_create_subscriber(participant_, q.get(), nullptr),
                            "dds_create_subscriber");
  } catch (...) {
    dds_delete(domain_);
    throw;
  }
}

DdsDomain::~DdsDomain() {
  // Deleting the domain deletes the participant and everything under it.
  dds_delete(domain_);
}

dds_entity_t DdsDomain::topic(const dds_topic_descriptor_t* descriptor, const char* name,
                              QosProfile qos) {
  std::unique_ptr<dds_qos_t, QosDeleter> q(make_qos(qos));
  return dds_check(dds_create_topic(participant_, descriptor, name, q.get(), nullptr),
                   "dds_create_topic");
}

dds_entity_t DdsDomain::writer(dds_entity_t topic, QosProfile qos) {
  std::unique_ptr<dds_qos_t, QosDeleter> q(make_qos(qos));
  return dds_check(dds_create_writer(publisher_, topic, q.get(), nullptr), "dds_create_writer");
}

dds_entity_t DdsDomain::reader(dds_entity_t topic, QosProfile qos) {
  std::unique_ptr<dds_qos_t, QosDeleter> q(make_qos(qos));
  return dds_check(dds_create_reader(subscriber_, topic, q.get(), nullptr), "dds_create_reader");
}

bool dds_wait_for_data(dds_entity_t reader, std::int64_t timeout_ns) {
  const dds_entity_t participant = dds_get_participant(reader);
  const dds_entity_t ws = dds_create_waitset(participant);
  if (ws < 0) return false;
  const dds_entity_t rc = dds_create_readcondition(reader, DDS_ANY_STATE);
  bool ready = false;
  if (rc >= 0 && dds_waitset_attach(ws, rc, rc) == DDS_RETCODE_OK) {
    ready = dds_waitset_wait(ws, nullptr, 0, timeout_ns) > 0;
  }
  if (rc >= 0) dds_delete(rc);
  dds_delete(ws);
  return ready;
}

}  // namespace cfrp::daemon
