#pragma once
// A small expected-like result: C++20 has no std::expected. Failures that come from data or devices
// are values (an Error with a stable code and a message for people); programmer mistakes are
// asserts.
#include <cassert>
#include <string>
#include <string_view>
#include <utility>
#include <variant>

namespace magrig {

enum class Errc {
  bad_input,      // malformed input: missing column, unparsable number, NaN/inf
  too_few_poses,  // not enough poses for the model
  degenerate,     // pose geometry cannot determine the model (level, narrow cone, coplanar)
  not_converged,  // the solver did not reach a usable solution
  not_ellipsoid,  // the fitted quadric is not an ellipsoid
  unsupported,    // the method needs data the input does not have
};

constexpr std::string_view to_string(Errc code) {
  switch (code) {
    case Errc::bad_input:
      return "bad_input";
    case Errc::too_few_poses:
      return "too_few_poses";
    case Errc::degenerate:
      return "degenerate";
    case Errc::not_converged:
      return "not_converged";
    case Errc::not_ellipsoid:
      return "not_ellipsoid";
    case Errc::unsupported:
      return "unsupported";
  }
  return "unknown";
}

struct Error {
  Errc code;
  std::string message;
};

// E is the error type: calib's Error here, drivers::DeviceError for devices.
template <typename T, typename E = Error>
class [[nodiscard]] Result {
 public:
  Result(T value) : v_(std::move(value)) {}  // NOLINT(google-explicit-constructor)
  Result(E error) : v_(std::move(error)) {}  // NOLINT(google-explicit-constructor)

  bool ok() const { return std::holds_alternative<T>(v_); }
  explicit operator bool() const { return ok(); }

  T& value() & {
    assert(ok());
    return std::get<T>(v_);
  }
  const T& value() const& {
    assert(ok());
    return std::get<T>(v_);
  }
  T&& value() && {
    assert(ok());
    return std::get<T>(std::move(v_));
  }
  T* operator->() { return &value(); }
  const T* operator->() const { return &value(); }
  T& operator*() & { return value(); }
  const T& operator*() const& { return value(); }

  const E& error() const {
    assert(!ok());
    return std::get<E>(v_);
  }

 private:
  std::variant<T, E> v_;
};

inline Error make_error(Errc code, std::string message) {
  return Error{code, std::move(message)};
}

}  // namespace magrig
