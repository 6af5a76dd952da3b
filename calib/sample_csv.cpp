#include "calib/sample_csv.hpp"

#include <charconv>
#include <cmath>
#include <cstdio>
#include <iterator>
#include <sstream>

#include "calib/attitude.hpp"

namespace magrig {
namespace {

std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t' || s.back() == '\r'))
    s.remove_suffix(1);
  return s;
}

void split(std::string_view line, std::vector<std::string_view>& out) {
  out.clear();
  size_t start = 0;
  while (true) {
    const size_t comma = line.find(',', start);
    out.push_back(trim(line.substr(
        start, comma == std::string_view::npos ? std::string_view::npos : comma - start)));
    if (comma == std::string_view::npos) break;
    start = comma + 1;
  }
}

std::optional<double> to_number(std::string_view s) {
  double v = 0;
  if (!s.empty() && s.front() == '+') s.remove_prefix(1);
  const auto [ptr, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (ec != std::errc() || ptr != s.data() + s.size() || s.empty()) return std::nullopt;
  return v;
}

}  // namespace

// The header names of SampleCsvParser::Known, in its order.
constexpr const char* kKnownNames[] = {
    "bx_nT",     "by_nT",    "bz_nT", "yaw_deg",     "pitch_deg", "roll_deg", "phi_deg",
    "theta_deg", "total_nT", "pose",  "num_samples", "spread_nT", "session",  "iron"};

std::optional<std::string_view> SampleCsvParser::cell(std::string_view column) const {
  const auto it = column_.find(column);
  if (it == column_.end() || static_cast<size_t>(it->second) >= cells_.size()) return std::nullopt;
  return cells_[static_cast<size_t>(it->second)];
}

std::optional<Error> SampleCsvParser::finish() const {
  if (header_.empty())
    return make_error(Errc::bad_input,
                      source_ + ": no header row (the file is empty or all comments)");
  return std::nullopt;
}

Result<std::optional<SampleCsvParser::Row>> SampleCsvParser::line(std::string_view raw) {
  ++line_no_;
  auto fail = [&](const std::string& why) {
    return make_error(Errc::bad_input, source_ + ":" + std::to_string(line_no_) + ": " + why);
  };
  const std::string_view trimmed = trim(raw);
  if (trimmed.empty() || trimmed.front() == '#') return std::optional<Row>();
  if (trimmed.find('\0') != std::string_view::npos) return fail("line contains a NUL byte");
  text_.assign(trimmed);
  split(text_, cells_);
  if (header_.empty()) {
    for (size_t i = 0; i < cells_.size(); ++i) {
      if (cells_[i].empty()) return fail("header column " + std::to_string(i + 1) + " has no name");
      if (!column_.emplace(std::string(cells_[i]), static_cast<int>(i)).second)
        return fail("header names column '" + std::string(cells_[i]) + "' twice");
    }
    const auto has = [&](const char* c) { return column_.count(c) > 0; };
    has_vector_ = has("bx_nT") || has("by_nT") || has("bz_nT");
    for (const char* c : {"bx_nT", "by_nT", "bz_nT"})
      if (has_vector_ && !has(c)) return fail(std::string("missing column ") + c);
    if (!has_vector_) {
      if (!has("total_nT"))
        return fail(
            "no field columns: need bx_nT,by_nT,bz_nT (vector form) or "
            "phi_deg,theta_deg,total_nT (scalar form)");
      for (const char* c : {"phi_deg", "theta_deg"})
        if (!has(c)) return fail(std::string("missing column ") + c + " (scalar form)");
    }
    for (const char* c : {"yaw_deg", "pitch_deg", "roll_deg"}) attitude_columns_ += has(c);
    if (has_vector_ && attitude_columns_ != 0 && attitude_columns_ != 3)
      return fail("attitude needs all of yaw_deg, pitch_deg, roll_deg");
    static_assert(std::size(kKnownNames) == kKnown);
    for (int k = 0; k < kKnown; ++k) {
      const auto it = column_.find(kKnownNames[k]);
      at_[k] = it == column_.end() ? -1 : it->second;
    }
    header_.assign(cells_.begin(), cells_.end());
    cells_.clear();
    return std::optional<Row>();
  }
  if (cells_.size() != header_.size())
    return fail("expected " + std::to_string(header_.size()) + " fields, found " +
                std::to_string(cells_.size()));
  Row row;
  row.line = line_no_;
  auto text_of = [&](Known k) { return cells_[static_cast<size_t>(at_[k])]; };
  auto number = [&](Known k) -> Result<double> {
    const std::string_view cell = text_of(k);
    const char* name = kKnownNames[k];
    auto v = to_number(cell);
    if (!v)
      return fail(std::string("column ") + name + ": cannot read '" + std::string(cell) +
                  "' as a number");
    if (!std::isfinite(*v)) return fail(std::string("column ") + name + ": value is not finite");
    return *v;
  };
  Observation& o = row.observation;
  if (has_vector_) {
    for (int k = 0; k < 3; ++k) {
      auto v = number(Known(bx + k));
      if (!v) return v.error();
      o.field_nT[k] = *v;
    }
    if (has_attitudes()) {
      auto y = number(yaw), p = number(pitch), r = number(roll);
      if (!y) return y.error();
      if (!p) return p.error();
      if (!r) return r.error();
      o.attitude = Attitude{*y, *p, *r};
    }
  } else {
    auto ph = number(phi), th = number(theta), tot = number(total);
    if (!ph) return ph.error();
    if (!th) return th.error();
    if (!tot) return tot.error();
    if (*tot <= 0) return fail("column total_nT: must be positive");
    o.field_nT = paper_eq1_vector(*ph, *th, *tot);
  }
  if (at_[pose] >= 0) {
    auto v = number(pose);
    if (!v) return v.error();
    if (!(*v >= 0 && *v <= 1e6) || *v != std::floor(*v))
      return fail("column pose: must be a whole number 0–1000000");
    o.pose = static_cast<int>(*v);
  }
  if (at_[samples] >= 0) {
    auto v = number(samples);
    if (!v) return v.error();
    if (!(*v >= 1 && *v <= 1e9) || *v != std::floor(*v))
      return fail("column num_samples: must be a whole number 1–1000000000");
    o.num_samples = static_cast<int>(*v);
  }
  if (at_[spread] >= 0) {
    auto v = number(spread);
    if (!v) return v.error();
    if (*v < 0) return fail("column spread_nT: must be ≥ 0");
    o.spread_nT = *v;
  }
  if (at_[session] >= 0) {
    const std::string_view s = text_of(session);
    row.session = parse_session(s);
    if (!row.session)
      return fail("column session: '" + std::string(s) + "' is neither without_iron nor with_iron");
  } else if (at_[iron] >= 0) {
    const std::string_view s = text_of(iron);
    if (s == "0")
      row.session = SessionKind::without_iron;
    else if (s == "1")
      row.session = SessionKind::with_iron;
    else
      return fail("column iron: '" + std::string(s) + "' must be 0 or 1");
  }
  return std::optional<Row>(std::move(row));
}

Result<SampleTable> parse_sample_csv(std::string_view text, std::string_view source) {
  SampleCsvParser parser{std::string(source)};
  SampleTable table;
  size_t pos = 0;
  while (pos <= text.size()) {
    const size_t nl = text.find('\n', pos);
    const std::string_view raw =
        text.substr(pos, nl == std::string_view::npos ? std::string_view::npos : nl - pos);
    pos = nl == std::string_view::npos ? text.size() + 1 : nl + 1;
    auto row = parser.line(raw);
    if (!row) return row.error();
    if (!*row) continue;
    SampleRow out{(*row)->observation, (*row)->session, (*row)->line, {}};
    for (const auto& c : parser.columns()) out.fields[c] = std::string(*parser.cell(c));
    table.rows.push_back(std::move(out));
  }
  if (auto e = parser.finish()) return *e;
  table.scalar_form = parser.scalar_form();
  table.has_attitudes = parser.has_attitudes();
  return table;
}

std::string write_sample_csv(const std::vector<SampleRow>& rows) {
  // Optional columns are written only when every row has them, so the file reads back as it was.
  bool attitudes = !rows.empty(), spreads = !rows.empty(), poses = !rows.empty();
  for (const auto& r : rows) {
    attitudes = attitudes && r.observation.attitude.has_value();
    poses = poses && r.observation.pose >= 0;  // -1: the source had no pose column
    spreads = spreads && r.observation.spread_nT.has_value();
  }
  std::ostringstream os;
  os << "session," << (poses ? "pose," : "") << (attitudes ? "yaw_deg,pitch_deg,roll_deg," : "")
     << "bx_nT,by_nT,bz_nT,num_samples" << (spreads ? ",spread_nT" : "") << "\n";
  // Fixed point (readable, 0.001 nT), as long as the number needs: no buffer to overflow.
  auto fixed = [](double v, int decimals) {
    const int n = std::snprintf(nullptr, 0, "%.*f", decimals, v);
    std::string out(static_cast<std::size_t>(n) + 1, '\0');
    std::snprintf(out.data(), out.size(), "%.*f", decimals, v);
    out.pop_back();
    return out;
  };
  for (const auto& r : rows) {
    const auto& o = r.observation;
    os << to_string(r.session.value_or(SessionKind::without_iron)) << ',';
    if (poses) os << o.pose << ',';
    if (attitudes)
      os << fixed(o.attitude->yaw_deg, 4) << ',' << fixed(o.attitude->pitch_deg, 4) << ','
         << fixed(o.attitude->roll_deg, 4) << ',';
    os << fixed(o.field_nT.x(), 3) << ',' << fixed(o.field_nT.y(), 3) << ','
       << fixed(o.field_nT.z(), 3) << ',' << o.num_samples;
    if (spreads) os << ',' << fixed(*o.spread_nT, 3);
    os << '\n';
  }
  return os.str();
}

}  // namespace magrig
