// The API's command table (daemon/commands.cpp) against docs/api.md: the same commands, and the
// same split into control and read-only ones that access control applies.
#include <gtest/gtest.h>

#include <fstream>
#include <regex>
#include <set>
#include <sstream>
#include <string>

#include "daemon/daemon.hpp"

using magrig::daemon::Daemon;

namespace {

std::string api_md() {
  std::ifstream in(std::string(MAGRIG_SOURCE_DIR) + "/docs/api.md");
  std::stringstream all;
  all << in.rdbuf();
  return all.str();
}

// The upper-case words of the parenthesis after `lead` ("Control commands (SUBMIT, …)").
std::set<std::string> listed_after(const std::string& text, const std::string& lead) {
  const auto at = text.find(lead + " (");
  EXPECT_NE(at, std::string::npos) << lead;
  if (at == std::string::npos) return {};
  const auto open = at + lead.size() + 2;
  const std::string inside = text.substr(open, text.find(')', open) - open);
  std::set<std::string> out;
  const std::regex word("\\b[A-Z]{2,}\\b");
  for (std::sregex_iterator m(inside.begin(), inside.end(), word), end; m != end; ++m)
    out.insert(m->str());
  return out;
}

}  // namespace

TEST(Commands, TheTableIsTheDocumentedAPI) {
  const std::string text = api_md();
  std::set<std::string> documented, control, read_only;
  const std::regex row("\n\\| `([A-Z]+)` ");
  for (std::sregex_iterator m(text.begin(), text.end(), row), end; m != end; ++m)
    documented.insert((*m)[1].str());
  std::set<std::string> table;
  for (const auto& c : Daemon::commands()) {
    EXPECT_TRUE(table.insert(std::string(c.cls)).second) << c.cls << " twice";
    EXPECT_NE(c.handle, nullptr) << c.cls;
    (c.control ? control : read_only).insert(std::string(c.cls));
  }
  EXPECT_EQ(table, documented) << "docs/api.md's command table and daemon/commands.cpp differ";
  EXPECT_EQ(control, listed_after(text, "Control commands"));
  EXPECT_EQ(read_only, listed_after(text, "Read-only commands"));
}
