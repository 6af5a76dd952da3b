// Keeps docs/api.md and docs/calibration-export.md true: their transcripts are re-run and
// compared with what they document.
#include <gtest/gtest.h>

#include <sys/wait.h>
#include <unistd.h>
#include <cstdlib>
#include <fstream>
#include <nlohmann/json.hpp>
#include <regex>
#include <sstream>
#include <vector>

#include "protocol/job_state.hpp"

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

// docs/calibration-export.md's YAML transcript, re-run: the text the same, its numbers within
// 10⁻⁶ (the fit's last digits differ between optimised and sanitised builds).
TEST(Docs, CalibrationExportTranscriptMatchesLiveOutput) {
  const std::string doc = slurp(std::string(MAGRIG_SOURCE_DIR) + "/docs/calibration-export.md");
  const std::string marker = "$ magrigctl calibration --fit fit.json --format yaml --units uT\n";
  const auto at = doc.find(marker);
  ASSERT_NE(at, std::string::npos);
  const auto end = doc.find("```", at);
  const std::string documented = doc.substr(at + marker.size(), end - at - marker.size());
  const std::string dir = ::testing::TempDir() + "magrig-docs-cal-" + std::to_string(::getpid());
  const std::string bin = MAGRIG_BIN_DIR;
  ASSERT_EQ(
      std::system(("mkdir -p " + dir + " && cd " + dir + " && " + bin +
                   "/magrig-sim generate --seed 2026 --readings 4 > demo.csv && " + bin +
                   "/magrigctl fit --json --session without_iron demo.csv > fit.json && " + bin +
                   "/magrigctl calibration --fit fit.json --format yaml --units uT > "
                   "out.yaml")
                      .c_str()),
      0);
  const std::string live = slurp(dir + "/out.yaml");
  std::system(("rm -rf " + dir).c_str());
  const std::regex number(R"([-+]?[0-9]+\.[0-9]+(e[-+][0-9]+)?)");
  auto split = [&](const std::string& text, std::vector<double>& numbers) {
    std::string skeleton;
    auto last = text.cbegin();
    for (std::sregex_iterator it(text.begin(), text.end(), number), e; it != e; ++it) {
      skeleton.append(last, (*it)[0].first);
      skeleton += "#";
      numbers.push_back(std::stod(it->str()));
      last = (*it)[0].second;
    }
    skeleton.append(last, text.cend());
    return skeleton;
  };
  std::vector<double> doc_numbers, live_numbers;
  EXPECT_EQ(split(documented, doc_numbers), split(live, live_numbers)) << live;
  ASSERT_EQ(doc_numbers.size(), live_numbers.size());
  for (size_t i = 0; i < doc_numbers.size(); ++i)
    EXPECT_NEAR(doc_numbers[i], live_numbers[i], 1e-6 * (1 + std::abs(live_numbers[i]))) << i;
}

// The README's rig configurations are what magrigd accepts: the first ```json block whole, and
// each later one (a "turntable" or "magnetometer" fragment) put in place of its section, pass
// magrigd --check-config.
TEST(Docs, TheReadmesRigConfigurationsAreValid) {
  const std::string readme = slurp(std::string(MAGRIG_SOURCE_DIR) + "/README.md");
  std::vector<std::string> blocks;
  for (size_t at = readme.find("```json\n"); at != std::string::npos;
       at = readme.find("```json\n", at + 1)) {
    const size_t start = at + 8, end = readme.find("```", start);
    ASSERT_NE(end, std::string::npos);
    blocks.push_back(readme.substr(start, end - start));
  }
  ASSERT_GE(blocks.size(), 3u) << "the README's configuration examples changed: update this test";
  const auto rig = nlohmann::json::parse(blocks[0]);
  const std::string dir = ::testing::TempDir() + "magrig-readme-" + std::to_string(::getpid());
  ASSERT_EQ(std::system(("mkdir -p " + dir).c_str()), 0);
  for (size_t n = 0; n < blocks.size(); ++n) {
    nlohmann::json config = rig;
    if (n > 0) config.update(nlohmann::json::parse("{" + blocks[n] + "}"));
    // Paths of this machine for what the package installs under /etc and /var.
    config["schedules_dir"] = std::string(MAGRIG_SOURCE_DIR) + "/config/schedules";
    config["store"] = {{"path", dir + "/magrigd.db"}};
    config["api"] = {{"unix_socket", dir + "/magrigd.sock"}};
    const std::string file = dir + "/readme-" + std::to_string(n) + ".json";
    std::ofstream(file) << config.dump(2);
    const std::string cmd = std::string(MAGRIG_BIN_DIR) + "/magrigd --check-config --config " +
                            file + " > " + dir + "/out 2>&1";
    const int rc = std::system(cmd.c_str());
    EXPECT_TRUE(WIFEXITED(rc) && WEXITSTATUS(rc) == 0) << file << ": " << slurp(dir + "/out");
  }
  std::system(("rm -rf " + dir).c_str());
}

// docs/api.md's job states are the ones the runner, the store and magrigctl name
// (protocol/job_state.hpp), each of them and no other.
TEST(Docs, TheJobStatesOfTheApiAreTheProgramsOwn) {
  std::ifstream in(std::string(MAGRIG_SOURCE_DIR) + "/docs/api.md");
  std::stringstream all;
  all << in.rdbuf();
  const std::string text = all.str();
  const auto begin = text.find("### Job states");
  ASSERT_NE(begin, std::string::npos);
  const std::string section = text.substr(begin, text.find("\n#", begin + 1) - begin);
  for (auto s : magrig::protocol::kJobStates) {
    std::string quoted(1, '`');  // built, not "`" + …: GCC 12 at -O3 warns falsely (-Wrestrict)
    quoted.append(to_string(s)).push_back('`');
    EXPECT_NE(section.find(quoted), std::string::npos)
        << to_string(s) << " is not in docs/api.md's job states";
  }
  // Every word an arrow of the diagram leads from or to is a state.
  const std::regex arrow("`([a-z_]+)`\\s*(?:→|⇄)|(?:→|⇄)\\s*`([a-z_]+)`");
  int named = 0;
  for (std::sregex_iterator m(section.begin(), section.end(), arrow), end; m != end; ++m, ++named) {
    const std::string word = (*m)[1].matched ? (*m)[1].str() : (*m)[2].str();
    EXPECT_TRUE(magrig::protocol::parse_job_state(word)) << "docs/api.md names a state " << word;
  }
  EXPECT_GE(named, 4);
}
