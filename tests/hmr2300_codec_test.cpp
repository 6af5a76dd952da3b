// HMR2300 wire format against the datasheet: 15 000 counts per gauss, binary records of three
// big-endian int16 and a CR (−1.0 G on an axis is the bytes 0xC5 0x68), ASCII records of 28 bytes.
#include <gtest/gtest.h>

#include <random>

#include "drivers/hmr2300_codec.hpp"

using namespace magrig;
using namespace magrig::drivers::hmr2300;

namespace {
std::string binary_record(int x, int y, int z) {
  std::string r;
  for (int v : {x, y, z}) {
    const auto u = static_cast<std::uint16_t>(static_cast<std::int16_t>(v));
    r += static_cast<char>(u >> 8);
    r += static_cast<char>(u & 0xFF);
  }
  return r + '\r';
}
}  // namespace

TEST(Hmr2300, CommandsAsInTheDatasheet) {
  EXPECT_EQ(write_enable(0), "*00WE\r");
  EXPECT_EQ(set_rate(0, 154), "*00R=154\r");
  EXPECT_EQ(binary_output(5), "*05B\r");
  EXPECT_EQ(ascii_output(5), "*05A\r");
  EXPECT_EQ(single_reading(0), "*00P\r");
  EXPECT_EQ(continuous(0), "*00C\r");
  EXPECT_EQ(query(0), "*00Q\r");
  EXPECT_EQ(read_id(), "*99ID=\r");
  EXPECT_TRUE(valid_rate(123));
  EXPECT_FALSE(valid_rate(200));
  EXPECT_EQ(parse_reply("OK\r"), Reply::ok);
  EXPECT_EQ(parse_reply("Re-enter\r"), Reply::reenter);
  EXPECT_EQ(parse_reply("WE_OFF\r"), Reply::write_disabled);
  EXPECT_EQ(serial_number(3), "*03#\r");
  EXPECT_EQ(parse_serial("SER# 0712345"), "0712345");
  EXPECT_EQ(parse_serial("SER#0712345 "), "0712345");
  EXPECT_EQ(parse_serial("SER# "), std::nullopt);       // no serial in it
  EXPECT_EQ(parse_serial("Re-enter"), std::nullopt);    // a unit without the query
  EXPECT_EQ(parse_serial("SER# 07 12"), std::nullopt);  // not one token
}

TEST(Hmr2300, BinaryGoldenBytes) {
  // −1.0 G = −15 000 counts = 0xC568; +1.0 G = 0x3A98; 0.
  const std::string bytes{'\xC5', '\x68', '\x3A', '\x98', '\x00', '\x00', '\r'};
  Decoder d(Format::binary);
  EXPECT_TRUE(d.feed(bytes).empty());  // one record alone is not yet proof of framing
  auto r = d.feed(bytes);
  ASSERT_EQ(r.size(), 2u);
  EXPECT_EQ(r[0].counts[0], -15000);
  EXPECT_EQ(r[0].counts[1], 15000);
  EXPECT_NEAR(r[0].field_nT().x(), -100000.0, 1e-9);  // 1 G = 100 000 nT
  EXPECT_NEAR(kNanoteslaPerCount, 6.6667, 1e-4);
}

TEST(Hmr2300, BinaryDataBytesEqualToCrAreFramedByCount) {
  // 0x0D0D = 3341 counts on every axis: every byte is a CR, yet the records are 7 bytes each.
  Decoder d(Format::binary);
  std::string stream;
  for (int i = 0; i < 5; ++i) stream += binary_record(0x0D0D, 0x0D0D, -0x0D0D);
  auto r = d.feed(stream);
  EXPECT_GE(r.size(), 4u);
  for (const auto& x : r) {
    EXPECT_EQ(x.counts[0], 3341);
    EXPECT_EQ(x.counts[2], -3341);
  }
}

TEST(Hmr2300, BinaryResynchronisesAfterGarbageAndCountsIt) {
  Decoder d(Format::binary);
  std::string stream = binary_record(1, 2, 3) + binary_record(4, 5, 6) + "\x01\x02\x03" +
                       binary_record(100, -200, 300) + binary_record(101, -201, 301) +
                       binary_record(102, -202, 302);
  std::vector<Reading> all;
  for (char c : stream) {  // byte by byte, as a slow serial line delivers it
    auto r = d.feed(std::string_view(&c, 1));
    all.insert(all.end(), r.begin(), r.end());
  }
  ASSERT_GE(all.size(), 4u);
  EXPECT_EQ(all[0].counts[0], 1);
  EXPECT_EQ(all[1].counts[0], 4);
  EXPECT_EQ(all.back().counts[0], 102);
  EXPECT_GT(d.bytes_discarded(), 0u);
}

TEST(Hmr2300, AsciiRecords) {
  EXPECT_EQ(kAsciiRecordBytes, std::string("-15,000    1,234      -56  \r").size());
  Decoder d(Format::ascii);
  auto r = d.feed("-15,000    1,234      -56  \r 2,253   -1,000   30,000  \r");
  ASSERT_EQ(r.size(), 2u);
  EXPECT_EQ(r[0].counts[0], -15000);
  EXPECT_EQ(r[0].counts[1], 1234);
  EXPECT_EQ(r[0].counts[2], -56);
  EXPECT_EQ(r[1].counts[2], 30000);
  // Truncated, out of range and garbage records are rejected and counted, not returned.
  auto bad = d.feed("-15,0\r 99,999    0    0  \rxyz\r 1  2  3  \r");
  ASSERT_EQ(bad.size(), 1u);
  EXPECT_EQ(bad[0].counts[2], 3);
  EXPECT_EQ(d.records_rejected(), 2u + 1u);
}

// Found by fuzzing: an overlong ASCII line was dropped only when it arrived in pieces, and its
// tail then decoded as a reading; now it is garbage up to its CR however reads split it.
TEST(Hmr2300, OverlongAsciiLineIsGarbageWhereverReadsSplitIt) {
  const std::string stream = std::string(3 * kAsciiRecordBytes, ' ') + std::string(90, ' ') +
                             " 3  -3   1  \r  1,000    2,000    3,000  \r";
  for (std::size_t piece : {stream.size(), std::size_t{1}, std::size_t{7}, std::size_t{64}}) {
    Decoder d(Format::ascii);
    std::vector<Reading> all;
    for (std::size_t at = 0; at < stream.size(); at += piece)
      for (const auto& r : d.feed(std::string_view(stream).substr(at, piece))) all.push_back(r);
    ASSERT_EQ(all.size(), 1u) << "piece " << piece;
    EXPECT_EQ(all[0].counts[0], 1000);
    EXPECT_EQ(d.records_rejected(), 1u) << "piece " << piece;
  }
}

TEST(Hmr2300, RandomBytesNeverCrash) {
  std::mt19937_64 rng(5);
  std::uniform_int_distribution<int> byte(0, 255);
  for (Format f : {Format::ascii, Format::binary}) {
    Decoder d(f);
    for (int i = 0; i < 2000; ++i) {
      std::string chunk(static_cast<size_t>(i % 40), '\0');
      for (char& c : chunk) c = static_cast<char>(byte(rng));
      for (const auto& r : d.feed(chunk))
        for (auto c : r.counts) EXPECT_LE(std::abs(int(c)), kMaxCounts);
    }
  }
}
