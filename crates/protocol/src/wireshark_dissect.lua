-- The generic part of the Tessera dissector (crates/protocol/src/wireshark_dissect.lua): every
-- table above it is generated from tessera-protocol.

local can_id = Field.new("can.id")
local can_len = Field.new("can.len")
local can_xtd = Field.new("can.flags.xtd")
local can_rtr = Field.new("can.flags.rtr")
local can_err = Field.new("can.flags.err")

tessera.fields = F

local function bits(id, shift, mask)
  return math.floor(id / 2 ^ shift) % (mask + 1)
end

local function set(f)
  local v = f()
  return v ~= nil and v.value == true
end

-- A little-endian field of at most 32 bits: assembled from at most five bytes, exact in a
-- double.
local function small(tvb, off, first, last, shift, len)
  local v = 0
  for i = last, first, -1 do
    v = v * 256 + tvb(off + i, 1):uint()
  end
  return math.floor(v / 2 ^ shift) % 2 ^ len
end

-- A wider field as Wireshark's UInt64.
local function wide(tvb, off, first, last, shift, len)
  local v = tvb(off + first, last - first + 1):le_uint64():rshift(shift)
  if len < 64 then
    v = v:band(UInt64(0xFFFFFFFF, 0xFFFFFFFF):rshift(64 - len))
  end
  return v
end

local function add_signals(tree, tvb, off, layout, summary)
  local switch = nil
  for _, s in ipairs(layout.signals) do
    if s.case == nil or s.case == switch then
      local first = math.floor(s.start / 8)
      local last = math.floor((s.start + s.len - 1) / 8)
      local shift = s.start - first * 8
      local range = tvb(off + first, last - first + 1)
      local v
      if s.len > 32 then
        v = wide(tvb, off, first, last, shift, s.len)
      else
        v = small(tvb, off, first, last, shift, s.len)
        if s.signed and v >= 2 ^ (s.len - 1) then
          v = v - 2 ^ s.len
        end
        if s.switch then
          switch = v
        end
        if s.factor ~= 1 then
          v = v * s.factor
        end
      end
      local item = tree:add(s.f, range, v)
      if s.status then
        for _, flag in ipairs(STATUS_FLAGS) do
          item:add_le(flag, range)
        end
      end
      local shown = tostring(v)
      if s.vals ~= nil and s.vals[v] ~= nil then
        shown = s.vals[v]
      end
      summary[#summary + 1] = s.name .. "=" .. shown
    end
  end
end

-- Identifier fields; returns the layout, the message name and a description for the Info
-- column, or nil and a problem.
local function header(tree, tvb, id, len)
  local command = bits(id, ID.command_shift, ID.command_mask)
  local direction = bits(id, ID.direction_shift, 1)
  tree:add(H.command, command)
  tree:add(H.direction, direction)
  if COMMANDS[command] == nil then
    return nil, string.format("unknown command 0x%02X", command)
  end
  if command == ID.bulk_command then
    local session = bits(id, ID.session_shift, ID.session_mask)
    local chunk = id % (ID.chunk_mask + 1)
    tree:add(H.session, session)
    tree:add(H.chunk, chunk)
    tree:add(H.image_offset, chunk * 8)
    if direction == 1 then
      return nil, "firmware chunk marked node to host"
    end
    return LAYOUTS[command * 2], "update_data",
      string.format("session %d chunk %d", session, chunk)
  end
  local abits = bits(id, ID.address_shift, ID.address_mask)
  local seq = bits(id, ID.seq_shift, ID.seq_mask)
  local code = id % (ID.reply_mask + 1)
  local a = ADDRESSES[abits]
  if a == nil then
    return nil, string.format("address bits 0x%03X are not a node, group or unassigned address", abits)
  end
  tree:add(H.address, a[1])
  if a[2] ~= nil then tree:add(H.module, a[2]) end
  if a[3] ~= nil then tree:add(H.board, a[3]) end
  if a[4] ~= nil then tree:add(H.positioner, a[4]) end
  tree:add(H.seq, seq)
  tree:add(H.reply_code, code)
  local where = string.format("%s seq=%d", a[1], seq)
  if direction == 0 then
    if code ~= 0 then
      return nil, string.format("request carries reply code %d", code)
    end
    return LAYOUTS[command * 2], nil, where
  end
  local layout = LAYOUTS[command * 2 + 1]
  if layout == nil then
    return nil, COMMANDS[command] .. " has no reply"
  end
  if code == 0 then
    return layout, nil, where
  end
  where = where .. " [" .. REPLY_TEXT[code] .. "]"
  if layout.kind == "report" or (TYPED_ON_ERROR[command] and len ~= 4) then
    return layout, layout.name .. "_" .. REPLY_NAMES[code], where
  end
  return REFUSAL, COMMANDS[command] .. "_rep_" .. REPLY_NAMES[code], where
end

function tessera.dissector(tvb, pinfo, tree)
  local idf, lenf = can_id(), can_len()
  if idf == nil or lenf == nil or not set(can_xtd) or set(can_rtr) or set(can_err) then
    return
  end
  local id, len = idf.value, lenf.value
  -- The payload follows the length byte, two reserved bytes and the FD flags byte.
  local off = lenf.offset + 4
  if len > 8 or tvb:len() < off + len then
    return
  end
  local t = tree:add(tessera, tvb(off - 8, 8 + len))
  local layout, name, where = header(t, tvb, id, len)
  pinfo.cols.protocol:set("Tessera")
  if layout == nil then
    t:add(H.problem, name)
    pinfo.cols.info:set("Tessera: " .. name)
    return
  end
  name = name or layout.name
  t:add(H.message, name)
  t:add(H.kind, layout.kind)
  local summary = {}
  if len ~= layout.dlc then
    local problem = string.format("payload is %d bytes, %s has %d", len, name, layout.dlc)
    t:add(H.problem, problem)
    summary[1] = problem
  elseif len > 0 then
    add_signals(t, tvb, off, layout, summary)
  end
  pinfo.cols.info:set(name .. " " .. where .. " " .. table.concat(summary, " "))
end

register_postdissector(tessera)
