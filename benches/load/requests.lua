-- wrk script: POST decisions (MODE=decisions), feedback (MODE=feedback) or decision batches of
-- QUERIES queries (MODE=batch) for users drawn from the whole population, with a bearer
-- token, counting answers by status (wrk's own Requests/sec counts every answer, errors too).
-- Environment: TOKEN (bearer), USERS (population size), MODE, QUERIES (default 100).
local token = os.getenv("TOKEN") or ""
local users = tonumber(os.getenv("USERS") or "100000")
local mode = os.getenv("MODE") or "decisions"
local queries = tonumber(os.getenv("QUERIES") or "100")
-- RATE: requests a second per wrk thread, paced on a schedule rather than by a fixed pause, so
-- the rate holds whatever the answers' latency (as long as the connections are enough to carry
-- it). 0 (the default) sends as fast as answers come back.
local rate = tonumber(os.getenv("RATE") or "0")
-- ARRIVALS=poisson draws the gaps between slots at random (exponentially, with the same mean),
-- as independent clients would send them; the default is evenly spaced slots.
local poisson = os.getenv("ARRIVALS") == "poisson"
local ffi = require("ffi")
ffi.cdef[[
  typedef struct { long tv_sec; long tv_nsec; } pace_timespec;
  int clock_gettime(int clock, pace_timespec *t);
]]
local clock = ffi.new("pace_timespec")
local function now_ms()
  ffi.C.clock_gettime(1, clock) -- CLOCK_MONOTONIC
  return tonumber(clock.tv_sec) * 1000 + tonumber(clock.tv_nsec) / 1e6
end
local next_slot = nil
local threads = {}

ok, shed, other = 0, 0, 0

function setup(thread)
  thread:set("id", #threads)
  table.insert(threads, thread)
end

function init(args)
  math.randomseed(1000 + id)
end

local function random_context()
  return string.format('{"front_gap_m":%d,"rear_gap_m":%d,"rear_speed_kph":%d}',
    40 + math.random(0, 40), 10 + math.random(0, 50), 80 + math.random(0, 20))
end

local function post(path, body)
  return wrk.format("POST", path,
    { ["Content-Type"] = "application/json", ["Authorization"] = "Bearer " .. token }, body)
end

function request()
  if mode == "batch" then
    local items = {}
    for i = 1, queries do
      items[i] = string.format('{"user_id":"user-%d","context":%s}', math.random(users), random_context())
    end
    return post("/v1/decisions/batch", '{"queries":[' .. table.concat(items, ",") .. ']}')
  end
  local context = random_context()
  local body
  if mode == "feedback" then
    local action = math.random(2) == 1 and "lane_change" or "lane_keep"
    body = string.format('{"reward":%d,"action":"%s","context":%s}', math.random(2) == 1 and 1 or -1, action, context)
  else
    body = '{"context":' .. context .. '}'
  end
  return post("/v1/users/user-" .. math.random(users) .. "/" .. mode, body)
end

-- The wait until this thread's next slot. A thread that fell behind catches up at once, but
-- banks no more than a second of missed slots. Defined only with a RATE: wrk puts every
-- request of a script with delay() through a timer, which costs it CPU on the same cores as
-- the server.
if rate > 0 then
  function delay()
    local now = now_ms()
    if next_slot == nil or next_slot < now - 1000 then next_slot = now end
    local gap = 1000 / rate
    if poisson then gap = -math.log(1 - math.random()) * gap end
    next_slot = next_slot + gap
    local wait = next_slot - now
    if wait <= 0 then return 0 end
    return math.floor(wait + 0.5)
  end
end

function response(status, headers, body)
  if status == 200 or status == 201 then ok = ok + 1 elseif status == 503 then shed = shed + 1 else other = other + 1 end
end

function done(summary, latency, requests)
  local o, s, x = 0, 0, 0
  for _, t in ipairs(threads) do
    o = o + t:get("ok"); s = s + t:get("shed"); x = x + t:get("other")
  end
  io.write(string.format("RESULT ok=%d shed=%d other=%d errors=%d duration_us=%d p99_all_us=%d\n",
    o, s, x, summary.errors.connect + summary.errors.read + summary.errors.write + summary.errors.timeout,
    summary.duration, latency:percentile(99)))
end
