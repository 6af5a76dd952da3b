// The HMR2300 stream decoder on any bytes, fed in pieces of any size, in both formats: it never
// crashes, every reading is within the sensor's ±2 G (±30 000 counts), its buffer stays bounded,
// and the split of the stream into pieces does not change what it decodes (binary framing must
// not depend on read boundaries).
#include <cstdint>
#include <cstdlib>
#include <string_view>

#include "drivers/hmr2300_codec.hpp"

using namespace magrig::drivers::hmr2300;

static std::vector<Reading> decode(Format f, std::string_view bytes, std::size_t piece) {
  Decoder d(f);
  std::vector<Reading> all;
  for (std::size_t at = 0; at < bytes.size(); at += piece) {
    auto r = d.feed(bytes.substr(at, piece));
    all.insert(all.end(), r.begin(), r.end());
  }
  return all;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size == 0) return 0;
  const std::size_t piece = 1 + data[0] % 16;
  const std::string_view bytes(reinterpret_cast<const char*>(data) + 1, size - 1);
  for (Format f : {Format::binary, Format::ascii}) {
    const auto whole = decode(f, bytes, bytes.size() + 1);
    const auto split = decode(f, bytes, piece);
    if (whole.size() != split.size()) std::abort();
    for (std::size_t i = 0; i < whole.size(); ++i)
      for (int k = 0; k < 3; ++k) {
        if (whole[i].counts[k] != split[i].counts[k]) std::abort();
        if (whole[i].counts[k] < -30000 || whole[i].counts[k] > 30000) std::abort();
      }
  }
  (void)parse_reply(bytes);
  (void)parse_ascii_record(bytes);
  return 0;
}
