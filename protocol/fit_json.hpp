#pragma once
// JSON forms of calibration results, shared by `magrigctl fit --json` and the daemon's API.
// Conventions (docs/api.md): units in key names, omit rather than send null.
#include <nlohmann/json.hpp>

#include "calib/calibration.hpp"
#include "calib/compensation.hpp"

namespace magrig::protocol {

nlohmann::json to_json(const Calibration& calibration);
nlohmann::json to_json(const SessionComparison& comparison);

// FIT's reply: to_json's, but beyond kMaxResidualsInReply observations `residuals_nT` gives way
// to `residuals_summary_nT` {count, rms, p50, p90, p99, max of |residual|}: a fit of 330 000
// samples would otherwise reply 8 MB, at a client's output limit (anyone can recompute every
// residual from the calibration and the data they sent).
inline constexpr std::size_t kMaxResidualsInReply = 10000;
nlohmann::json fit_reply_json(const Calibration& calibration,
                              std::size_t max_residuals = kMaxResidualsInReply);

}  // namespace magrig::protocol
