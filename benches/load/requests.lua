-- wrk script: POST decisions (MODE=decisions), feedback (MODE=feedback) or decision batches of
-- QUERIES queries (MODE=batch) for users drawn from the whole population, with a bearer
-- token, counting answers by status (wrk's own Requests/sec counts every answer, errors too).
-- Environment: TOKEN (bearer), USERS (population size), MODE, QUERIES (default 100).
local token = os.getenv("TOKEN") or ""
local users = tonumber(os.getenv("USERS") or "100000")
local mode = os.getenv("MODE") or "decisions"
local queries = tonumber(os.getenv("QUERIES") or "100")
-- DELAY_MS: pause between a connection's requests, to hold a fixed rate (rate = connections × 1000 / DELAY_MS).
local delay_ms = tonumber(os.getenv("DELAY_MS") or "0")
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

function delay()
  return delay_ms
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
