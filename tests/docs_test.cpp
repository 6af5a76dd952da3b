// Keeps docs/api.md true: its transcript is re-run and compared with the documented object.
#include <gtest/gtest.h>

#include <unistd.h>
#include <cstdlib>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

namespace {
std::string slurp(const std::string& path) {
  std::ifstream in(path);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

void expect_same(const nlohmann::json& doc, const nlohmann::json& live, const std::string& where) {
  ASSERT_EQ(doc.type(), live.type()) << where;
  if (doc.is_object()) {
    for (auto it = live.begin(); it != live.end(); ++it)
      EXPECT_TRUE(doc.contains(it.key())) << where << "." << it.key() << " undocumented";
    for (auto it = doc.begin(); it != doc.end(); ++it) {
      ASSERT_TRUE(live.contains(it.key())) << where << "." << it.key() << " no longer sent";
      expect_same(it.value(), live[it.key()], where + "." + it.key());
    }
  } else if (doc.is_array()) {
    ASSERT_EQ(doc.size(), live.size()) << where;
    for (size_t i = 0; i < doc.size(); ++i)
      expect_same(doc[i], live[i], where + "[" + std::to_string(i) + "]");
  } else if (doc.is_number() && where.size() >= 7 && where.substr(where.size() - 7) == ".time_s") {
    // A timing differs from run to run: documented, but not compared.
  } else if (doc.is_number()) {
    EXPECT_NEAR(doc.get<double>(), live.get<double>(), 1e-6 * (1 + std::abs(live.get<double>())))
        << where;
  } else {
    EXPECT_EQ(doc, live) << where;
  }
}
}  // namespace

TEST(Docs, ApiTranscriptMatchesLiveOutput) {
  const std::string doc = slurp(std::string(MAGRIG_SOURCE_DIR) + "/docs/api.md");
  const std::string marker = "$ magrigctl fit --json --session without_iron demo.csv\n";
  const auto at = doc.find(marker);
  ASSERT_NE(at, std::string::npos);
  const auto line_end = doc.find('\n', at + marker.size());
  const auto documented =
      nlohmann::json::parse(doc.substr(at + marker.size(), line_end - at - marker.size()));

  const std::string dir = ::testing::TempDir() + "magrig-docs-" + std::to_string(::getpid());
  const std::string bin = MAGRIG_BIN_DIR;
  ASSERT_EQ(std::system(("mkdir -p " + dir + " && " + bin +
                         "/magrig-sim generate --seed 2026 --readings 4 > " + dir +
                         "/demo.csv && " + bin + "/magrigctl fit --json --session without_iron " +
                         dir + "/demo.csv > " + dir + "/out.json")
                            .c_str()),
            0);
  const auto live = nlohmann::json::parse(slurp(dir + "/out.json"));
  expect_same(documented, live, "fit");
  std::system(("rm -rf " + dir).c_str());
}
