// The deterministic workload shared by the crash test and its child process: checkpoint `seq`
// of a run with `seed` writes the bricks dirty_keys(seed, seq), each with content
// brick_bytes(key, seq). A stored brick therefore says which checkpoint wrote it.
#pragma once

#include <cstdint>
#include <cstring>
#include <optional>
#include <random>
#include <set>
#include <vector>

namespace cfrp::store::testing {

constexpr std::int64_t kKeySpace = 2048;

inline std::vector<std::int64_t> dirty_keys(std::uint64_t seed, std::int64_t seq) {
  std::mt19937_64 rng(seed * 0x9E3779B97F4A7C15ull + static_cast<std::uint64_t>(seq));
  const int n = 1 + static_cast<int>(rng() % 48);
  std::set<std::int64_t> keys;
  while (static_cast<int>(keys.size()) < n) keys.insert(static_cast<std::int64_t>(rng() % kKeySpace));
  return {keys.begin(), keys.end()};
}

// 16-byte header (key, seq) then a pseudo-random payload of 48..6000 bytes.
inline std::vector<std::uint8_t> brick_bytes(std::int64_t key, std::int64_t seq) {
  std::mt19937_64 rng(static_cast<std::uint64_t>(key) * 1000003ull + static_cast<std::uint64_t>(seq));
  const std::size_t n = 48 + rng() % 5953;
  std::vector<std::uint8_t> out(16 + n);
  std::memcpy(out.data(), &key, 8);
  std::memcpy(out.data() + 8, &seq, 8);
  for (std::size_t i = 0; i < n; ++i) out[16 + i] = static_cast<std::uint8_t>(rng());
  return out;
}

// The checkpoint that wrote `bytes`, if they are an intact brick of `key`.
inline std::optional<std::int64_t> brick_seq(std::int64_t key, const std::vector<std::uint8_t>& bytes) {
  if (bytes.size() < 16) return std::nullopt;
  std::int64_t k = 0, seq = 0;
  std::memcpy(&k, bytes.data(), 8);
  std::memcpy(&seq, bytes.data() + 8, 8);
  if (k != key || seq <= 0) return std::nullopt;
  if (brick_bytes(key, seq) != bytes) return std::nullopt;
  return seq;
}

}  // namespace cfrp::store::testing
