// The daemon's DDS side (Cyclone DDS C API; types in idl/cfrp.idl, topics and QoS in docs/dds.md).
//
// DdsDomain owns one Cyclone domain (configured from DdsConfig, never from the environment) and
// one participant. DdsWriter<T>/DdsReader<T> wrap a topic + writer/reader with one of the named
// QoS profiles. Everything here is for the daemon and `cfrp-inspect view`; the pipeline talks to
// the Publisher interface (daemon/publisher.h), never to DDS directly.
//
// Thread safety: Cyclone entities are thread-safe; a DdsWriter may be used from one thread at a
// time per sample buffer (write() copies the sample out before returning).
#pragma once

#include <dds/dds.h>

#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

namespace cfrp::daemon {

// Where and how the daemon speaks DDS ([dds] in the config, docs/config.md).
struct DdsConfig {
  std::uint32_t domain_id = 0;
  std::string partition = "cell";       // one partition per cell (DESIGN §4b)
  std::string interface_address;        // "" = Cyclone's choice; e.g. "127.0.0.1"
  bool multicast = true;                // off: unicast discovery to `peers`
  std::vector<std::string> peers;       // unicast discovery peers (addresses)
  std::string discovery_tag;            // isolates runs sharing a host (tests); "" = none
  std::size_t socket_receive_buffer_bytes = 8u << 20;  // large map samples
  std::size_t max_message_size_bytes = 65000;

  std::vector<std::string> validate() const;
};

// The Cyclone XML for `config` (what dds_create_domain receives).
std::string cyclone_xml(const DdsConfig& config);

class DdsError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// Named QoS profiles (docs/dds.md).
enum class QosProfile {
  kStatus,     // reliable, keep-last 1, volatile
  kLatched,    // reliable, keep-last 1, transient-local (snapshot, health)
  kStream,     // reliable, keep-last 16, volatile (map updates)
  kCommands,   // reliable, keep-all, volatile
  kBestEffort  // best effort, keep-last 1 (diagnostics)
};

class DdsDomain {
 public:
  // Throws DdsError when Cyclone rejects the configuration (bad interface address, ...).
  explicit DdsDomain(const DdsConfig& config);
  ~DdsDomain();
  DdsDomain(const DdsDomain&) = delete;
  DdsDomain& operator=(const DdsDomain&) = delete;

  dds_entity_t participant() const { return participant_; }
  dds_entity_t publisher() const { return publisher_; }
  dds_entity_t subscriber() const { return subscriber_; }
  // Creates (or finds) the topic of `descriptor` named `name` with the profile's QoS.
  dds_entity_t topic(const dds_topic_descriptor_t* descriptor, const char* name, QosProfile qos);
  // Writer/reader on `topic` in the configured partition.
  dds_entity_t writer(dds_entity_t topic, QosProfile qos);
  dds_entity_t reader(dds_entity_t topic, QosProfile qos);

 private:
  dds_entity_t domain_ = 0, participant_ = 0, publisher_ = 0, subscriber_ = 0;
};

// Throws DdsError with `what` and Cyclone's message when `rc` is negative.
dds_return_t dds_check(dds_return_t rc, const char* what);

// A typed writer: T is an idlc-generated struct, `descriptor` its *_desc.
template <typename T>
class DdsWriter {
 public:
  DdsWriter(DdsDomain& domain, const dds_topic_descriptor_t* descriptor, const char* name,
            QosProfile qos)
      : writer_(domain.writer(domain.topic(descriptor, name, qos), qos)) {}
  // False (counted by the caller) when Cyclone refuses the sample; never throws, never blocks
  // longer than the reliability max-blocking time of the profile.
  bool write(const T& sample) { return dds_write(writer_, &sample) == DDS_RETCODE_OK; }
  // Readers currently matched (for tests and `view`).
  std::uint32_t matched_readers() const {
    dds_publication_matched_status_t s{};
    return dds_get_publication_matched_status(writer_, &s) == DDS_RETCODE_OK ? s.current_count
                                                                              : 0;
  }
  dds_entity_t entity() const { return writer_; }

 private:
  dds_entity_t writer_;
};

// A typed reader using loans: take() hands each sample to `fn(const T&)` and returns the loan.
template <typename T>
class DdsReader {
 public:
  DdsReader(DdsDomain& domain, const dds_topic_descriptor_t* descriptor, const char* name,
            QosProfile qos)
      : reader_(domain.reader(domain.topic(descriptor, name, qos), qos)) {}
  template <typename Fn>
  int take(Fn&& fn, int max_samples = 64) {
    void* samples[64] = {};
    dds_sample_info_t infos[64];
    if (max_samples > 64) max_samples = 64;
    const dds_return_t n = dds_take(reader_, samples, infos, max_samples, max_samples);
    if (n <= 0) return 0;
    int valid = 0;
    for (dds_return_t i = 0; i < n; ++i) {
      if (!infos[i].valid_data) continue;
      fn(*static_cast<const T*>(samples[i]));
      ++valid;
    }
    dds_return_loan(reader_, samples, n);
    return valid;
  }
  // Blocks up to `timeout_ns` until data is available; true if there is.
  bool wait(std::int64_t timeout_ns);
  dds_entity_t entity() const { return reader_; }

 private:
  dds_entity_t reader_;
};

// Waits on a read condition of `reader` (helper of DdsReader::wait).
bool dds_wait_for_data(dds_entity_t reader, std::int64_t timeout_ns);

template <typename T>
bool DdsReader<T>::wait(std::int64_t timeout_ns) {
  return dds_wait_for_data(reader_, timeout_ns);
}

}  // namespace cfrp::daemon
